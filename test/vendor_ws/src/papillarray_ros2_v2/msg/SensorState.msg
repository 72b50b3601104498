# Test stand-in for the PapillArray ROS 2 driver's SensorState (package papillarray_ros2_v2).
std_msgs/Header header
int64 tus                   # controller timestamp (us)
PillarState[] pillars       # 9 pillars
float32 gfx                 # global force (N)
float32 gfy
float32 gfz
float32 gtx                 # global torque (N*mm), about the centre pillar's tip
float32 gty
float32 gtz
float32 friction_est        # estimated friction coefficient, -1 when none
float32 target_grip_force   # (N), -1 when none
bool is_sd_active
bool is_ref_loaded
bool is_contact
