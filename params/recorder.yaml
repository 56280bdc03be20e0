# recorder node (ued_ros/ros/recorder_node.py): rosbag2 via rosbags, MCAP by default.
/**/recorder:
  ros__parameters:
    topics: [level_assignment, teacher_events, teacher_state, protagonist/episode, protagonist/policy_stats, protagonist/sim_stats]
    bag_path: ued_bag
    storage: mcap                 # mcap | sqlite3
    split_every_s: 0.0
    catch_up: true                # take what publishers sent before the recorder joined
    executor: single
