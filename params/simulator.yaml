# simulator node (ued_ros/ros/simulator_node.py). Values: paper Table 2 where it has one.
/**/simulator:
  ros__parameters:
    env: Hopper-v5                # Gymnasium MuJoCo v5 id (paper: HalfCheetah, Ant, Swimmer, Hopper, Walker2d, Humanoid)
    # env_options: ['xml_file=robots/my_robot.xml', 'healthy_z_range=0.2,1.0']  # the env's
    #   constructor options (ued-ros train --env-option; docs/DEPLOY.md 4); unset: the env's own
    num_envs: 1                   # env slots per simulator (paper: 16 processes; one slot each)
    seed: 0                       # global slot i uses seed + i
    simulator_index: 0            # k of K simulators per role: serves global slots k*num_envs..; ued-ros train sets it
    role: protagonist
    max_episode_steps: 0          # 0: the env's own limit (1000 for the paper's envs)
    initial_level_timeout_s: 30.0 # start on the unmodified env if no teacher answers by then
    resend_period_s: 30.0         # fallback: republish an unanswered state (a restarted policy is served when it appears)
    stats_period_s: 2.0
    executor: events              # events | single (events: ~20 % more lockstep steps/s, bench/perf.py)
    pipeline_groups: 1            # slot groups in flight at once; 2 overlaps stepping with acting (many slots)
