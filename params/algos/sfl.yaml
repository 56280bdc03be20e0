# SFL, Sampling For Learnability (Rutherford et al. 2024, "No Regrets"; beyond the paper this
# project reproduces). Every T training steps: score N uniform levels by learnability p(1 - p)
# with episodes of the current policy (learn=false, origin scoring: no gradient, not stored,
# counted in the budget), keep the top K; each training episode plays a buffer level with
# probability rho, else a fresh uniform level. docs/SFL.md; ued_ros/core/teachers/sfl.py.
# Values for the paper budget (5.76M steps, 16 slots); params/scales/*.yaml scale N, K, T and
# the scoring length down for the shorter budgets. SFL's own values (its code):
# JaxNav N=5000 K=100 rho=0.5 T=50 updates of 131,072 steps, rollout 1000 steps (2x the time
# limit); MiniGrid N=25000 K=1000 T=100 updates of 65,536 steps, rollout 2000; XLand N=40000
# K=8192 T=1, rollout 10x the time limit.
/**/teacher:
  ros__parameters:
    algo: sfl
    algo_config:
      num_levels: 64          # N. SFL scores 5000-40000 levels per rebuild on a GPU at no budget
                              # cost; here each scoring step is a budgeted env step: 64 x 2 x
                              # <=500 = <=64k steps per rebuild against T = 125k training steps,
                              # <=34 % of the run (SFL JaxNav: 5M scoring per 6.55M training
                              # steps, 43 %). 64 levels are 1.3 % of SFL's 5000 per round
      episodes_per_level: 2   # SFL rolls out 2x the time limit (JaxNav 1000 / 500): >= 2
                              # episodes per level; p then takes 0, 1/2 or 1 (more: finer p,
                              # proportionally more scoring steps)
      buffer_size: 16         # K = 25 % of N: SFL keeps 2 % (JaxNav), 4 % (MiniGrid), 20 %
                              # (XLand); 2 % of 64 would be one level, too few for 16 slots
      buffer_prob: 0.5        # rho: SFL NUM_ENVS_FROM_SAMPLED / NUM_ENVS = 128 / 256 (JaxNav,
                              # MiniGrid)
      rebuild_every: 125000   # T in training (learn) steps: 5.76M / 125k = 46 rebuilds per run
                              # if scoring were free, as SFL's 3e8 steps / (50 x 131,072) = 46
                              # (JaxNav; MiniGrid 46 too); with the scoring steps in the budget,
                              # 30 at the worst case (ued-ros sfl-cost --plan --scale paper
                              # --steps 5760000). Training steps, not episodes: SFL's T counts
                              # updates of a fixed step count; episode lengths grow 10-50x
      outcome: auto           # survival where the env terminates (Hopper, Walker2d, Ant,
                              # Humanoid), threshold for HalfCheetah and Swimmer
      threshold_kind: relative
      threshold: 0.5          # success = at least half the policy's return on the default level
                              # (same round, same scoring length): levels at the edge of ability
/**/simulator:
  ros__parameters:
    scoring_max_steps: 500    # scoring rollout length: half the time limit. Survival = 500 steps
                              # without falling; the threshold rule compares 500-step returns
