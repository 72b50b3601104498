# The mask projector on an Intel RealSense camera run by realsense-ros 4.x, started as
#   ros2 launch realsense2_camera rs_launch.py align_depth.enable:=true \
#     rgb_camera.color_profile:=1280x720x30 depth_module.depth_profile:=1280x720x30
# (camera_namespace and camera_name "camera": topics under /camera/camera/). Colour is raw
# rgb8 (640x480 to 1280x720), depth is aligned to colour in 16UC1 millimetres, intrinsics
# come from the colour camera_info. Load it after frontend.yaml:
#   ros2 run cmlf_ros mask_projector_node --ros-args \
#     --params-file $(ros2 pkg prefix cmlf_ros)/share/cmlf_ros/config/frontend.yaml \
#     --params-file $(ros2 pkg prefix cmlf_ros)/share/cmlf_ros/config/realsense.yaml
# The world pose of the colour optical frame still comes on /camera/pose (no tf2 here): publish
# it from the hand-eye calibration, latched. docs/real-rig.md has the details.
mask_projector_node:
  ros__parameters:
    color_topic: /camera/camera/color/image_raw
    compressed_topic: /camera/camera/color/image_raw/compressed
    depth_topic: /camera/camera/aligned_depth_to_color/image_raw
    camera_info_topic: /camera/camera/color/camera_info
    # raw frames only: a driver that also publishes compressed ones is warned about once
    color_source: raw
    # the scene references that texture is read against (docs/rigs.md): the table in front of
    # the object and a brighter background that no arm passes, [x, y, w, h] image fractions.
    # Point them at this camera's view of the table and the wall.
    reference_low_roi: [0.0, 0.92, 1.0, 0.08]
    reference_high_roi: [0.0, 0.0, 1.0, 0.10]
