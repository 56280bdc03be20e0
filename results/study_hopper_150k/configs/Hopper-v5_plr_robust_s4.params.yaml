/**/simulator:
  ros__parameters: {env: Hopper-v5, executor: events, initial_level_timeout_s: 30.0,
    max_episode_steps: 0, num_envs: 1, obs_mode: full, pipeline_groups: 1, resend_period_s: 30.0,
    role: protagonist, run_id: hopper_v5_plr_robust_s4_031025, scoring_max_steps: 200,
    seed: 4, simulator_index: 0, stats_period_s: 2.0}
/**/policy:
  ros__parameters:
    checkpoint_every: 10000
    checkpoint_replay: true
    env: Hopper-v5
    eval_episodes: 10
    eval_interval: 10000
    executor: events
    gae_lambda: 0.95
    log_dir: /work/study/sweep/runs/Hopper-v5_plr_robust_s4/logs
    num_envs: 1
    obs_mode: full
    resume: true
    role: protagonist
    run_id: hopper_v5_plr_robust_s4_031025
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
      update_threads: 0
      updates_per_interval: 1000
      value_samples: 4
      value_score_td: soft
    score_episodes: true
    score_warmup_episodes: true
    simulators: 1
    stats_period_s: 2.0
    total_steps: 150000
/**/curriculum:
  ros__parameters:
    executor: single
    num_envs: 1
    roles: [protagonist]
    run_id: hopper_v5_plr_robust_s4_031025
    set_timeout_s: 5.0
    simulator_name: simulator
    simulators: 1
/**/teacher:
  ros__parameters:
    algo: plr_robust
    algo_config: {capacity: 495, duplicate_tolerance: 0.0, eviction: weight, min_fill_ratio: 0.05,
      replay_prob: 0.5, replay_schedule: fixed, score_alpha: 1.0, score_function: positive_value_loss,
      score_transform: rank, staleness_coef: 0.3, staleness_temperature: 1.0, staleness_transform: power,
      temperature: 0.3}
    checkpoint_every_episodes: 100
    checkpoint_path: /work/study/sweep/runs/Hopper-v5_plr_robust_s4/checkpoints/teacher.pt
    env: Hopper-v5
    executor: single
    log_dir: /work/study/sweep/runs/Hopper-v5_plr_robust_s4/logs
    resume: true
    run_id: hopper_v5_plr_robust_s4_031025
    seed: 4
    stats_period_s: 1.0
    torch_threads: 1
    varied: ['']
/**/recorder:
  ros__parameters:
    bag_path: /work/study/sweep/runs/Hopper-v5_plr_robust_s4/bag
    executor: single
    run_id: hopper_v5_plr_robust_s4_031025
    split_every_s: 0.0
    storage: mcap
    topics: [level_assignment, teacher_events, teacher_state, curriculum_events, protagonist/episode,
      protagonist/policy_stats, protagonist/sim_stats]
