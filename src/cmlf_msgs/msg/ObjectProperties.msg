# The filter's belief about the handled object after step `step` (DESIGN.md section 4).
# header.stamp is the step time t_k; header.frame_id the world frame.
# properties are ordered: shape, size, visual_texture, stiffness, mass, friction.
#   shape          class index (0 cylinder, 1 ellipsoid, 2 cube, 3 cuboid, 4 hexagonal prism), unit "class"
#   size           object height (m)
#   visual_texture surface brightness, 0 black .. 1 white, unit "1"
#   stiffness      foam cover stiffness (Pa)
#   mass           (kg)
#   friction       Coulomb friction coefficient, unit "1"

std_msgs/Header header
uint32 step                                  # filter step k since episode start (0-based)
string model_id                              # identifier of the model that produced the belief
PropertyEstimate[] properties                # 6 entries, order above
geometry_msgs/PoseWithCovariance pose        # world <- object pose estimate
float32[] visual_latent_mean                 # mean of [z^V, y^V] (or the shared latent)
float32[] visual_latent_var                  # its diagonal variance
float32[] tactile_latent_mean                # mean of [z^T, y^T] (empty for a shared latent)
float32[] tactile_latent_var
bool visual_observed                         # a visual observation was fused at this step
bool tactile_observed                        # a tactile observation was fused at this step
float32 v2t_prior_weight                     # mean precision share of the V->T cross-modal prior, [0, 1]
float32 t2v_prior_weight                     # mean precision share of the T->V cross-modal prior, [0, 1]
