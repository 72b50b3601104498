# One sample of a PapillArray-style tactile sensor (600 Hz).
# header.frame_id is the sensor frame (e.g. "tactile_left"); header.stamp the sample time.

uint8 LEFT = 0
uint8 RIGHT = 1

std_msgs/Header header
uint8 sensor_id            # LEFT (0) or RIGHT (1)
PillarState[] pillars      # 9 pillars, ids 0..8
float32 gfx                # global force along x (N), sensor frame
float32 gfy                # global force along y (N)
float32 gfz                # global normal force (N)
float32 gtx                # global torque about x (N*m)
float32 gty                # global torque about y (N*m)
float32 gtz                # global torque about z (N*m), torsion about the sensor normal
bool is_contact            # any pillar in contact
