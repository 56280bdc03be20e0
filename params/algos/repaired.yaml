# REPAIRED (Jiang et al. 2021b): the PAIRED generator (rewarded with regret) feeds robust-PLR
# level buffers, one per student as in dcd, each scored by its student's grounded value loss;
# students train only on replayed levels (new generator levels: no gradient updates).
# Paper section 4.1.1, Table 1. Needs two roles; the policies score episodes (score_episodes).
/**/teacher:
  ros__parameters:
    algo: repaired
    algo_config:
      regret: paired                  # or flexible (flexible PAIRED, dcd)
      episodes_per_round: 1           # episodes per student on a level before its regret; dcd
                                      # plays a num_steps budget (2048 bipedal, 256 minigrid),
                                      # so N >= 1 varies. 1: the paper does not say, and every
                                      # extra episode on an eval-only level costs training
      score_function: max_mc          # dcd: one buffer per student, scored by its grounded value
                                      # loss (mg_25b_repaired.json grounded_signed = max_mc);
                                      # round_regret: one buffer scored by the PAIRED regret
      lr: 0.0003                      # dcd adversary / paper Table 2
      adam_eps: 0.00001               # dcd / CleanRL
      clip_coef: 0.2                  # PPO paper / dcd
      epochs: 8                       # dcd adv_ppo_epoch
      minibatches: 1                  # 16 levels make one minibatch
      rollout_size: 16                # one level per process of 16 (Table 2)
      entropy_coef: 0.01              # dcd adv_entropy_coef
      value_coef: 0.5
      max_grad_norm: 0.5              # dcd
      normalize_rewards: true         # dcd adv_normalize_returns
      normalize_advantages: true
      hidden_sizes: [64, 64]          # dcd MLPBase
      noise_dim: 10                   # dcd random_z_dim
      init_log_std: 0.0
      squash: tanh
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
/**/curriculum:
  ros__parameters:
    roles: [protagonist, antagonist]
