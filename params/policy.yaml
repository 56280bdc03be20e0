# policy node: SAC student (ued_ros/ros/policy_node.py, ued_ros/core/sac/config.py).
/**/policy:
  ros__parameters:
    env: Hopper-v5
    # env_options: ['xml_file=robots/my_robot.xml', 'healthy_z_range=0.2,1.0']  # the env's
    #   constructor options (ued-ros train --env-option; docs/DEPLOY.md 4); unset: the env's own
    role: protagonist
    num_envs: 1                   # env slots of all its simulators together (simulators x each one's num_envs)
    simulators: 1                 # simulator processes serving it (ued-ros train --simulators K); action, sim_<k>/action
    total_steps: 0                # env steps over all slots; 0 = run until stopped (paper: 5,760,000)
    gae_lambda: 0.95              # GAE lambda of PLR scores (dcd default)
    score_episodes: true          # value scores of finished episodes; train / launch set it per algorithm
    score_warmup_episodes: true   # false: episodes with a warm-up (random-action) step are reported unscored
    checkpoint_every: 10000
    checkpoint_replay: false
    eval_interval: 16000          # paper section 5.1: evaluate every 16,000 steps ...
    eval_episodes: 10             # ... averaged over 10 rollouts
    stats_period_s: 2.0
    executor: events              # events | single, as the simulator's
    sac:
      hidden_sizes: [256, 256]    # paper Table 2: 2 hidden layers, 256 units
      actor_lr: 0.0003            # paper Table 2: learning rate 3e-4
      critic_lr: 0.0003
      alpha_lr: 0.0003
      batch_size: 256             # paper Table 2
      buffer_size: 1000000        # paper Table 2: replay buffer 1e6
      gamma: 0.99
      tau: 0.005
      learning_starts: 5000
      update_interval: 16000      # paper Table 2: update interval 16000 steps
      updates_per_interval: 16000 # paper Table 2: update times 16000
      autotune_alpha: true
      init_alpha: 1.0
      normalize_obs: true         # paper Table 2
      normalize_reward: true      # paper Table 2
      obs_clip: 10.0
      reward_clip: 10.0
      value_samples: 4            # action samples of V(s) = E[min Q - alpha log pi]
      value_score_td: soft        # PLR TD error: soft (r - alpha log pi + gamma V' - V) or plain
      torch_threads: 1            # one thread per process: 2 threads collapse when cores are shared
      # threads of the updates. -1 (auto) times each update phase's first updates at
      # torch_threads and at up to 4 threads (the cores there are), runs the rest at the faster
      # and falls back when the cores become shared (core/sac/phase_threads.py; the policy logs
      # each change); at one update per env step (the default scale) the same plan runs over
      # windows of 500 update calls, timing whole lockstep rounds. One run alone gains the
      # simulator's idle core, runs that share the cores keep one thread (docs/PERFORMANCE.md
      # "Update threads chosen per phase"). 0: torch_threads; N: N threads in calls of several
      # updates (2 makes runs that share the cores several times slower; ued-ros sweep warns).
      update_threads: -1
      # twin critics' passes of the fused update on 2 threads (bit-identical to 1): a small gain
      # in the graph with a wide spread between runs (docs/PERFORMANCE.md, from
      # results/bench/critic_threads_*.json); 1 because a study's --jobs 2 puts a second run on
      # the core the helper thread would use. Try 2 for one run on an otherwise idle machine.
      critic_threads: 1
      device: cpu
      fused_adam: true
      update_impl: fused          # hand-written backward (sac/fused.py); autograd = the reference
      seed: 0
