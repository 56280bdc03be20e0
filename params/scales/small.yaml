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
      # sfl: 3 rebuilds in 20k steps; <= 16 x 2 x 200 = 6.4k scoring steps each
      rebuild_every: 5000
      num_levels: 16
      buffer_size: 4
/**/simulator:
  ros__parameters:
    scoring_max_steps: 200        # sfl scoring rollouts
