# CLUTR (Azad et al. 2023): a VAE pretrained on random levels of the training box (before the
# curriculum starts, cached) gives a latent space in which a PAIRED-style PPO teacher acts;
# levels are decoded from it. Students learn on all levels. Paper section 4.1.3, Table 1.
/**/teacher:
  ros__parameters:
    algo: clutr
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
      latent_bound: 3.0               # generator box in latent space: 3 sigma of the VAE prior
      vae_latent_dim: 0               # 0: one latent per varied parameter (measured: fewer loses levels)
      vae_hidden_sizes: [32, 32]
      vae_lr: 0.001
      vae_steps: 2000
      vae_batch_size: 256
      vae_kl_weight: 0.01             # measured: 1.0 collapses the posterior on this tiny space
      cache_dir: .cache/ued_ros/vae   # pretrained VAE weights, keyed by env/params/seed/settings
/**/curriculum:
  ros__parameters:
    roles: [protagonist, antagonist]
