/**/simulator:
  ros__parameters: {env: Hopper-v5, executor: events, initial_level_timeout_s: 30.0,
    max_episode_steps: 0, num_envs: 1, obs_mode: full, pipeline_groups: 1, resend_period_s: 30.0,
    role: protagonist, run_id: hopper_v5_clutr_s4_b446ce, seed: 4, simulator_index: 0,
    stats_period_s: 2.0}
/**/policy:
  ros__parameters:
    checkpoint_every: 10000
    checkpoint_replay: false
    env: Hopper-v5
    eval_episodes: 5
    eval_interval: 2000
    executor: events
    gae_lambda: 0.95
    log_dir: /work/main/sweeps/study_hopper/runs/Hopper-v5_clutr_s4/logs
    num_envs: 1
    obs_mode: full
    resume: true
    role: protagonist
    run_id: hopper_v5_clutr_s4_b446ce
    sac:
      actor_lr: 0.0003
      alpha_lr: 0.0003
      autotune_alpha: true
      batch_size: 256
      buffer_size: 1000000
      critic_lr: 0.0003
      device: cpu
      fused_adam: true
      gamma: 0.99
      hidden_sizes: [256, 256]
      init_alpha: 1.0
      learning_starts: 2000
      normalize_obs: true
      normalize_reward: true
      obs_clip: 10.0
      reward_clip: 10.0
      seed: 4
      tau: 0.005
      torch_threads: 1
      update_impl: fused
      update_interval: 1000
      updates_per_interval: 1000
      value_samples: 4
      value_score_td: soft
    score_episodes: false
    simulators: 1
    stats_period_s: 2.0
    total_steps: 50000
/**/curriculum:
  ros__parameters:
    executor: single
    num_envs: 1
    roles: [protagonist, antagonist]
    run_id: hopper_v5_clutr_s4_b446ce
    set_timeout_s: 5.0
    simulator_name: simulator
    simulators: 1
/**/teacher:
  ros__parameters:
    algo: clutr
    algo_config:
      adam_eps: 1.0e-05
      cache_dir: .cache/ued_ros/vae
      clip_coef: 0.2
      entropy_coef: 0.01
      episodes_per_round: 1
      epochs: 8
      hidden_sizes: [64, 64]
      init_log_std: 0.0
      latent_bound: 3.0
      lr: 0.0003
      max_grad_norm: 0.5
      minibatches: 1
      noise_dim: 10
      normalize_advantages: true
      normalize_rewards: true
      regret: paired
      rollout_size: 16
      squash: tanh
      vae_batch_size: 256
      vae_hidden_sizes: [32, 32]
      vae_kl_weight: 0.01
      vae_latent_dim: 0
      vae_lr: 0.001
      vae_steps: 2000
      value_coef: 0.5
    checkpoint_every_episodes: 100
    checkpoint_path: /work/main/sweeps/study_hopper/runs/Hopper-v5_clutr_s4/checkpoints/teacher.pt
    env: Hopper-v5
    executor: single
    log_dir: /work/main/sweeps/study_hopper/runs/Hopper-v5_clutr_s4/logs
    resume: true
    run_id: hopper_v5_clutr_s4_b446ce
    seed: 4
    stats_period_s: 1.0
    torch_threads: 1
    varied: ['']
/**/recorder:
  ros__parameters:
    bag_path: /work/main/sweeps/study_hopper/runs/Hopper-v5_clutr_s4/bag
    executor: single
    run_id: hopper_v5_clutr_s4_b446ce
    split_every_s: 0.0
    storage: mcap
    topics: [level_assignment, teacher_events, teacher_state, curriculum_events, protagonist/episode,
      protagonist/policy_stats, protagonist/sim_stats, antagonist/episode, antagonist/policy_stats,
      antagonist/sim_stats]
