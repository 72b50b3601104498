# cmlf pipeline: what a launch file would do, in one file.
#   ros2 run cmlf_ros pipeline [--config this.yaml] [--bag BAG] [--rate R] [--record OUT]
# Two sections: `pipeline` (which processes, replay / record options) and
# `parameters` (ROS 2 params-file content, handed to every process with --params-file).
# Relative paths are relative to the directory the pipeline is started from.
pipeline:
  grace_period: 120.0      # s the nodes get at most to flush after the replay has finished
  flush:                   # ... but stop as soon as these topics were quiet for `idle` s
    topics: [/object_properties]
    idle: 10.0             # s of silence that ends the run (the replay has finished)
    min_messages: 1        # ... counted only once the filter has published something
    # ... or sooner: once /object_properties has one belief per step of the bag (counted from
    # its /gripper/action with the nodes' step-grid rule), 1 s of quiet is enough
    complete_topic: /object_properties
    settle: 1.0
  shutdown_timeout: 5.0    # s per escalation step: SIGINT -> SIGTERM -> SIGKILL
  startup_timeout: 30.0    # s to wait for every node to be in the ROS graph (and the recorder
                           # to have subscribed) before the replay starts anyway
  startup_delay: 0.5       # s more before the replay starts
  # Fast DDS transport settings for max-rate replay (bigger shared-memory queues, 50 ms
  # heartbeats: see that file); exported as FASTRTPS_DEFAULT_PROFILES_FILE unless set
  dds_profile: fastdds_lossless_replay.xml
  # Environment of every child process, unless already set. glibc malloc keeps the memory it
  # frees (no trimming; blocks up to 64 MiB from the heap instead of a fresh mmap each): the
  # replay's decompressed chunks and 300 kB images were otherwise mapped and unmapped over and
  # over, and on a VM the first touch of fresh memory is slow (200 MB: 1.37 s fresh, 0.04 s
  # reused, measured on the 2-core dev machine). Replay alone, 4 interleaved runs each:
  # 48.0-51.5 k -> 48.6-55.0 k msg/s, 46-58 k -> 31 k page faults.
  env:
    MALLOC_MMAP_THRESHOLD_: 67108864
    MALLOC_TRIM_THRESHOLD_: 1073741824
    MALLOC_TOP_PAD_: 67108864

  replay:
    bag: bags/hexagonal_prism_h175_t4__c05__r0  # rosbag2 directory, .mcap or .db3 (override: --bag)
    rate: 1.0              # playback rate, 0 = max rate (override: --rate)
    # Start playing once these topics have a subscriber (at most --wait-timeout s):
    # superquadric, mask projector, tactile restructurer and filter all listen to the actions
    wait_for_subscribers:
      - /camera/points
      - /tactile/left/state
      - /tactile/right/state
      - /gripper/action:4
    qos_overrides: replay_qos_lossless.yaml   # lossless max-rate replay (see that file)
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

parameters:
  /**:
    ros__parameters:
      use_sim_time: true   # every node follows the replay's /clock (the replay itself ignores this)
      reliable_inputs: true  # lossless replay: nodes subscribe sensor streams reliable (see qos_overrides)
  # The replay is lossless (flow control), so a timeout only has to end a stream that really
  # ended; generous values keep a loaded machine's scheduling hiccups from ever counting as
  # missing data (a live rig would use config/frontend.yaml's shorter ones).
  superquadric_node:
    ros__parameters:
      # the simulator's exploration plan has 3 views (sim/bag_writer.py): fit on the third,
      # without waiting for wall-clock timeouts (a bag with more views per episode: set this,
      # or 0 to fit at palpation onset)
      exploration_views: 3
      # fallbacks only: a lossless replay always delivers the episode's first action, and
      # keep-all back-pressure can stall the replay for seconds between two exploration views
      # (5 s once fitted 2 of 3 views)
      quiet_time_s: 20.0
      onset_settle_s: 5.0
  mask_projector_node:
    ros__parameters:
      step_timeout_s: 30.0
      superquadric_timeout_s: 30.0
      # a step whose action stream has not reached t_k waits this long for it; bags whose
      # actions come only on phase change (a rig's controller) wait this long at every step
      action_wait_s: 1.0
  tactile_restructurer_node:
    ros__parameters:
      step_timeout_s: 30.0
  filter_node:
    ros__parameters:
      step_timeout: 30.0
      action_wait_s: 1.0
