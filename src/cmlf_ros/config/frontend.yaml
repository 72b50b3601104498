# Default parameters of the perception front end (ROS 2 params file).
#   ros2 run cmlf_ros superquadric_node --ros-args --params-file $(ros2 pkg prefix cmlf_ros)/share/cmlf_ros/config/frontend.yaml
# Every parameter is declared with a descriptor and range (ros2 param describe <node> <name>).
superquadric_node:
  ros__parameters:
    points_topic: /camera/points
    action_topic: /gripper/action
    world_frame: world
    reliable_inputs: false  # true for lossless max-rate replay (config/replay_qos_lossless.yaml)
    table_z: 0.0            # support plane height (m)
    quiet_time_s: 1.0       # fit when no new view came for this long (or at palpation onset)
    onset_settle_s: 0.2     # ... at onset: this long after the onset and the last view (views in flight)
    exploration_views: 0    # >0: fit as soon as this many views arrived (the rig's exploration plan)
    min_points: 200
    max_views: 16
    max_points: 3000        # points subsampled for the fit
    marker_alpha: 0.6
    seed: 0

mask_projector_node:
  ros__parameters:
    color_topic: /camera/color/image_raw
    compressed_topic: /camera/color/image_raw/compressed
    depth_topic: /camera/depth/image_raw
    camera_info_topic: /camera/color/camera_info
    camera_pose_topic: /camera/pose
    superquadric_topic: /object/superquadric
    gripper_pose_topic: /gripper/pose
    action_topic: /gripper/action
    joint_states_topic: /gripper/joint_states   # measured finger opening: release where actions are stale
    width_joints: [gripper_width]               # the driver's joints whose positions sum to the opening
    width_scale: 1.0                            # m per unit of that sum
    width_offset_m: 0.0                         # the opening where the joints read 0
    world_frame: world
    reliable_inputs: false
    qos_depth: 300          # image subscription queue depth
    crop_size_px: 240       # fixed square crop side (px); never rescaled with the object
    lift_margin_m: 0.12     # crop centred lift_margin/2 above the initial object centre
    dilate_px: 1
    refine_with_depth: true
    margin_front_m: 0.005   # occluders (fingers) in front of the rendered surface
    margin_back_m: 0.015    # background behind the rendered surface
    release_open_margin_m: 0.003
    max_frame_age_s: 0.3333333333333333
    step_timeout_s: 0.5
    action_wait_s: 0.05     # longest wait for an action at or after t_k (event-driven controllers)
    superquadric_timeout_s: 3.0
    frame_buffer: 1000
    num_steps: 99
    min_coverage: 0.001
    refine_slip: true       # in-grasp slip correction of the attached pose from depth (core.inhand_pose)
    drop_finger_pixels: true
    finger_margin_m: 0.002
    finger_half_width_x_m: 0.011   # finger footprint in the tool frame: the bundled simulator's gripper
    finger_z_min_m: -0.042
    finger_z_max_m: 0.018
    table_z: 0.0
    # scene references for texture (docs/rigs.md): [x, y, w, h] image fractions of the table in
    # front of the object and of a brighter static background; w or h 0 switches one off
    reference_low_roi: [0.0, 0.92, 1.0, 0.08]
    reference_high_roi: [0.0, 0.0, 1.0, 0.10]
    # largest principal point error registered against the depth image before grasp (px, 0: off;
    # core/mask_registration.py)
    register_max_shift_px: 6

tactile_restructurer_node:
  ros__parameters:
    left_topic: /tactile/left/state
    right_topic: /tactile/right/state
    action_topic: /gripper/action
    output_topic: /cmlf/tactile_obs
    raw_decode: true        # raw CDR subscription + numpy decode (typed: false)
    reliable_inputs: false
    qos_depth: 10000
    step_timeout_s: 0.5
    num_steps: 99
    buffer_s: 60.0
    frame_id: tool0
    realtime_priority: 0    # 1-99: SCHED_RR for the node's threads (window latency on a loaded host; needs CAP_SYS_NICE)
