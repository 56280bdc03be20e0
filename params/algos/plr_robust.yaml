# PLR-robust (Jiang et al. 2021b): regret-based scores, replay, and NO gradient updates on
# newly generated levels (their episodes only score them). Paper section 4.1.5, Table 1.
/**/teacher:
  ros__parameters:
    algo: plr_robust
    algo_config:
      score_function: positive_value_loss  # regret estimate; dcd robust PLR configs (max_mc also available)
      capacity: 10000                 # paper Table 2: level buffer size
      score_transform: rank           # PLR paper / dcd: h_i = 1 / rank(S_i)
      temperature: 0.3                # beta in P_S ~ h^(1/beta); jaxued maze_plr (dcd default 0.1)
      staleness_coef: 0.3             # mixture P = (1 - rho) P_S + rho P_C; dcd staleness_coef
      staleness_transform: power      # P_C(i) ~ (c - C_i); dcd default
      staleness_temperature: 1.0
      replay_prob: 0.5                # dcd plr configs
      replay_schedule: fixed          # default; P(replay) = replay_prob once warm (jaxued). The
                                      # paper does not say; dcd defaults to "proportionate",
                                      # min(fill, replay_prob): at the paper budget (~5,760
                                      # episodes, 10,000 rows, fill <= 0.44) that replays ~24 %
                                      # of episodes instead of ~46 % (scripted estimate)
      min_fill_ratio: 0.05            # dcd's "rho" (minimum fill before replay); see scales/paper.yaml
      duplicate_tolerance: 0.0        # continuous levels: exact duplicates do not occur
      score_alpha: 1.0                # dcd level_replay_alpha: new score replaces the old
      eviction: weight                # replace the lowest replay weight P(i), staleness included
                                      # (jaxued _get_next_idx, dcd replay_support), and only by
                                      # a higher score; "score": the lowest score instead
