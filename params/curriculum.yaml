# curriculum node (ued_ros/ros/curriculum_node.py).
/**/curriculum:
  ros__parameters:
    roles: [protagonist]          # [protagonist, antagonist] for paired / repaired / clutr
    simulator_name: simulator
    simulators: 1                 # simulator processes per role (ued-ros train --simulators K): <role>/simulator, <role>/sim_<k>/simulator
    num_envs: 1                   # slots of each simulator: global slot s -> simulator s // num_envs
    set_timeout_s: 5.0
    executor: single
