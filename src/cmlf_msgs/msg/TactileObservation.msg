# One tactile window of the filter's step grid (DESIGN.md section 6).
# header.stamp is the step time t_k; the window covers (t_k - 1/3 s, t_k].
# header.frame_id is the gripper tool frame.

std_msgs/Header header
builtin_interfaces/Time window_start   # t_k - 1/3 s (exclusive start of the window)
uint32 rows                            # samples in the window (80, at 240 Hz)
uint32 cols                            # channels per sample (80)
string[] channel_names                 # cols names, e.g. "x/global_force/s0"
float32[] data                         # rows x cols, row-major, SI units (N, N*m)
uint32 missing_samples                 # samples that were gap-filled (dropped, NaN or inf)
