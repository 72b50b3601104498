# QoS the replay offers instead of the recorded one (rosbag2 --qos-profile-overrides-path
# format; keys may be globs). Sensor streams are recorded best effort, as a live rig
# publishes them. Offered reliable keep-all, to subscribers that set
# `reliable_inputs: true` (reliable keep-all too), every message arrives at max-rate
# replay: a subscriber that falls behind buffers (at most the bag's size) instead of
# losing samples, which a keep-last writer or reader would overwrite.
/tactile/*: {reliability: reliable, history: keep_all}
/hub_*/sensor_*: {reliability: reliable, history: keep_all}
/camera/camera/*: {reliability: reliable, history: keep_all}
/camera/color/image_raw: {reliability: reliable, history: keep_all}
/camera/color/image_raw/compressed: {reliability: reliable, history: keep_all}
/camera/depth/*: {reliability: reliable, history: keep_all}
/camera/points: {reliability: reliable, history: keep_all}
/gripper/pose: {reliability: reliable, history: keep_all}
/gripper/joint_states: {reliability: reliable, history: keep_all}
# The actions define the step grid: transient local (and deep enough for a whole
# episode) so that a node that matches late still gets the episode's first action.
/gripper/action: {reliability: reliable, durability: transient_local, depth: 5000}
