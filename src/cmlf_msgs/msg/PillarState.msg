# State of one pillar of a PapillArray-style tactile sensor.
# Displacements and forces are expressed in the parent sensor's frame
# (header.frame_id of the TactileSensorState): z along the sensor normal, pointing
# out of the sensor into the object; x, y tangential.

# slip_state values (Contactile convention)
int8 SLIP_INELIGIBLE = -2
int8 SLIP_LOST_CONTACT = -1
int8 SLIP_CONTACT = 1
int8 SLIP_TANGENTIAL_LOADING = 2
int8 SLIP_SLIPPED = 3

uint8 id            # pillar index 0..8, row-major over the 3x3 array
float32 dx          # pillar tip displacement along x (m)
float32 dy          # pillar tip displacement along y (m)
float32 dz          # pillar tip displacement along z (m), compression positive
float32 fx          # force on the pillar along x (N)
float32 fy          # force on the pillar along y (N)
float32 fz          # force on the pillar along z (N), normal force positive
bool in_contact     # the pillar touches the object
int8 slip_state     # one of the SLIP_* constants
