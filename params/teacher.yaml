# teacher node (ued_ros/ros/teacher_node.py). Algorithm hyperparameters: params/algos/<algo>.yaml
/**/teacher:
  ros__parameters:
    algo: dr                      # dr | plr | plr_robust | accel | paired | repaired | clutr
    env: Hopper-v5
    # env_options: ['xml_file=robots/my_robot.xml', 'healthy_z_range=0.2,1.0']  # the env's
    #   constructor options (ued-ros train --env-option; docs/DEPLOY.md 4); unset: the env's own
    seed: 0
    varied: ['']                  # empty: the schema default (Swimmer: viscosity, gear_scale)
    checkpoint_every_episodes: 100
    stats_period_s: 1.0
    torch_threads: 1              # one per process (two collapse when cores are shared)
    executor: single
