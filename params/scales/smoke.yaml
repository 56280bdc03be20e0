# Scale "smoke": minutes on 2 cores, for CI. Checks that everything runs, not that it learns.
/**/simulator:
  ros__parameters:
    scoring_max_steps: 50         # sfl scoring rollouts
    max_episode_steps: 200
/**/policy:
  ros__parameters:
    max_episode_steps: 200
    eval_interval: 400
    eval_episodes: 2
    checkpoint_every: 400
    sac:
      learning_starts: 200
      update_interval: 50
      updates_per_interval: 10
      batch_size: 64
      buffer_size: 100000
/**/teacher:
  ros__parameters:
    algo_config:
      capacity: 100
      min_fill_ratio: 0.05
      rollout_size: 4
      vae_steps: 300
      # sfl: a rebuild every 200 training steps; <= 4 x 2 x 50 = 400 scoring steps each
      rebuild_every: 200
      num_levels: 4
      buffer_size: 2
