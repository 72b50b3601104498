# Gripper action a_t = (d, v_z, v_beta) and interaction phase (30 Hz).
# header.frame_id is the gripper tool frame.

uint8 IDLE = 0
uint8 PALPATION = 1
uint8 GRASP = 2
uint8 LIFT = 3
uint8 ROTATE = 4
uint8 PLACE = 5

std_msgs/Header header
float32 gripper_width        # d: commanded finger opening (m)
float32 lift_velocity        # v_z: commanded vertical velocity of the tool (m/s), up positive
float32 rotation_velocity    # v_beta: commanded rotation rate about the grasp axis (tool y, finger closing direction) (rad/s)
uint8 phase                  # one of the phase constants above
