# Scale "cpu": a few hours on a laptop per sweep. Same update ratio as the paper (1 update per
# env step), in phases of 1000 steps / 1000 updates instead of 16000 / 16000.
/**/policy:
  ros__parameters:
    eval_interval: 5000
    eval_episodes: 5
    checkpoint_every: 10000
    sac:
      learning_starts: 2000
      update_interval: 1000
      updates_per_interval: 1000
# Teacher: replay starts after capacity * min_fill_ratio = 50 levels.
/**/teacher:
  ros__parameters:
    algo_config:
      capacity: 2000
      min_fill_ratio: 0.025
      # sfl: a rebuild every 10k training steps (the first past the 2k warm-up); <= 16 x 2 x
      # 200 = 6.4k scoring steps each: in the study's 50k steps 3 rebuilds and <= 38 % scoring
      # at worst (every episode at full length), 4 when early falls cut the scoring short
      # (ued-ros sfl-cost --plan); K = 4 of 16 keeps K/N at the paper preset's 25 %
      rebuild_every: 10000
      num_levels: 16
      buffer_size: 4
/**/simulator:
  ros__parameters:
    scoring_max_steps: 200        # sfl scoring rollouts (Hopper's zero-action fall: ~141 steps)
