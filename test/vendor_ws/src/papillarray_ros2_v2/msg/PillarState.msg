# Test stand-in for the PapillArray ROS 2 driver's PillarState (package papillarray_ros2_v2).
# Same field names, types and order as the driver publishes; units as the driver uses them.
std_msgs/Header header
int32 id            # pillar index 0..8
float32 dx          # tip displacement (mm)
float32 dy
float32 dz
float32 fx          # force on the pillar (N)
float32 fy
float32 fz
bool in_contact
int32 slip_state    # -2 ineligible, -1 lost contact, 1 contact, 2 tangential loading, 3 slipped
