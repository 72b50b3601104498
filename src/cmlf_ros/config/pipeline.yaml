# cmlf pipeline: what a launch file would do, in one file.
#   ros2 run cmlf_ros pipeline [--config this.yaml] [--bag BAG] [--rate R] [--record OUT]
# Two sections: `pipeline` (which processes, replay / record options) and
# `parameters` (ROS 2 params-file content, handed to every process with --params-file).
# Relative paths are relative to the directory the pipeline is started from.
pipeline:
  grace_period: 3.0        # s the nodes get to flush after the replay has finished
  shutdown_timeout: 5.0    # s per escalation step: SIGINT -> SIGTERM -> SIGKILL
  startup_delay: 1.0       # s between starting the nodes and starting the replay

  replay:
    bag: bags/episode_000  # rosbag2 directory, .mcap or .db3 (override: --bag)
    rate: 1.0              # playback rate, 0 = max rate (override: --rate)
    # Start playing once these topics have a subscriber (at most --wait-timeout s):
    wait_for_subscribers:
      - /camera/points
      - /tactile/left/state
      - /tactile/right/state
      - /gripper/action
    args: [--delay, "0.5", --wait-timeout, "30"]   # any other replay option (replay --help)

  record:
    enabled: false         # or: --record OUTPUT
    output: runs/pipeline_bag
    topics: [/object_properties]
    overwrite: true

  nodes:                   # started in this order, before the replay
    - name: superquadric_node
      package: cmlf_ros
      executable: superquadric_node
    - name: mask_projector_node
      package: cmlf_ros
      executable: mask_projector_node
    - name: tactile_restructurer_node
      package: cmlf_ros
      executable: tactile_restructurer_node
    - name: filter_node
      package: cmlf_ros
      executable: filter_node
      enabled: false       # switch on once filter_node is an executable

parameters:
  /**:
    ros__parameters:
      use_sim_time: true   # every node follows the replay's /clock (the replay itself ignores this)
  superquadric_node:
    ros__parameters: {}
  mask_projector_node:
    ros__parameters: {}
  tactile_restructurer_node:
    ros__parameters: {}
  filter_node:
    ros__parameters: {}
