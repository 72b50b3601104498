# Superquadric fitted to the object's point cloud.
# header.frame_id is the world frame; pose is world <- object (superquadric) frame,
# the object frame centred at the superquadric centre with z up along a3.

string CYLINDER = "cylinder"
string ELLIPSOID = "ellipsoid"
string CUBE = "cube"
string CUBOID = "cuboid"
string HEXAGONAL_PRISM = "hexagonal_prism"

std_msgs/Header header
float64 a1                 # half-extent along object x (m)
float64 a2                 # half-extent along object y (m)
float64 a3                 # half-extent along object z (m)
float64 epsilon1           # shape exponent along z (dimensionless, 0.1..2)
float64 epsilon2           # shape exponent in the xy plane (dimensionless, 0.1..2)
geometry_msgs/Pose pose    # world <- object frame
float64 fit_rmse           # RMS radial distance of the inlier points to the surface (m)
uint32 num_points          # points used in the fit
string shape_class         # nearest primitive, one of the string constants above
