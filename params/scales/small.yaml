# Scale "small": the README's main job (about ten minutes on 2 cores).
# The paper's schedule is 16000 updates every 16000 steps (1 update per env step); at a budget of
# 20k steps that would mean one single update phase, so this preset keeps the same ratio with
# updates after every step (CleanRL's schedule). It shows learning, not the paper's numbers.
/**/policy:
  ros__parameters:
    eval_interval: 2000
    eval_episodes: 5
    checkpoint_every: 5000
    sac:
      learning_starts: 1000
      update_interval: 1
      updates_per_interval: 1
# Teacher: a level buffer that fills within a short run (keys apply to algorithms that have
# them). Replay starts after capacity * min_fill_ratio = 20 levels.
/**/teacher:
  ros__parameters:
    algo_config:
      capacity: 1000
      min_fill_ratio: 0.02
      rollout_size: 8
      vae_steps: 2000
      # sfl: a rebuild every 5k training steps; <= 8 x 2 x 200 = 3.2k scoring steps each: in
      # 20k steps 2 rebuilds and <= 32 % scoring at worst, about the paper preset's 33 %
      # (ued-ros sfl-cost --plan --scale small --steps 20000); K/N = 25 % as there
      rebuild_every: 5000
      num_levels: 8
      buffer_size: 2
/**/simulator:
  ros__parameters:
    scoring_max_steps: 200        # sfl scoring rollouts
