# PAIRED (Dennis et al. 2020): a PPO generator proposes levels and is rewarded with the regret
# max(antagonist return) - mean(protagonist return), clipped at 0; two SAC students play every
# level and both learn from it (paper section 4.1.6, Table 1). Needs two roles.
/**/teacher:
  ros__parameters:
    algo: paired
    algo_config:
      regret: paired                  # or flexible (flexible PAIRED, dcd)
      episodes_per_round: 1           # episodes per student on a level before its regret; dcd
                                      # plays a num_steps budget (2048 bipedal, 256 minigrid),
                                      # so N >= 1 varies. 1: the paper does not say, and every
                                      # extra episode on a level costs new-level throughput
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
/**/curriculum:
  ros__parameters:
    roles: [protagonist, antagonist]
