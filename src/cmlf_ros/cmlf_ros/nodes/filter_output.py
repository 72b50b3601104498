"""The filter node's /object_properties (``nodes.filter_node``): the published belief (or the
CMLF read-out), the latents and the object pose with its covariance."""
from __future__ import annotations

from typing import Any, Callable

import numpy as np
from cmlf_msgs.msg import ObjectProperties, PropertyEstimate, Superquadric
from geometry_msgs.msg import PoseWithCovariance

from ..core.visual_observer import EpisodeObjectPose
from .conversions import matrix_to_pose_msg, ns_to_stamp

# Position/orientation std of the pose estimate before grasp comes from the fit
# residual; after grasp the no-slip attachment adds this much per second of holding.
ATTACHED_POSE_DRIFT_M_PER_S = 0.001


def pose_with_covariance(track: EpisodeObjectPose | None, sq: Superquadric | None, t_k_ns: int,
                         tool_pose: Callable[[int], Any]) -> PoseWithCovariance:
    """World <- object pose at t_k with a diagonal covariance (m², rad²) from `track` (None: no
    superquadric yet, then a zero pose with a huge covariance); `tool_pose(t)` gives the latest
    (stamp, 4x4 T_world_tool) at or before t."""
    pwc = PoseWithCovariance()
    cov = np.zeros((6, 6))
    if track is None or sq is None:
        np.fill_diagonal(cov, 1e6)
        pwc.covariance = cov.ravel().tolist()
        return pwc
    T = track.pose(t_k_ns, tool_pose)
    sigma = max(float(sq.fit_rmse), 1e-4) + ATTACHED_POSE_DRIFT_M_PER_S * track.held_s(t_k_ns)
    pwc.pose = matrix_to_pose_msg(T)
    ang = sigma / max(float(min(sq.a1, sq.a2, sq.a3)), 1e-3)
    np.fill_diagonal(cov, [sigma**2] * 3 + [ang**2] * 3)
    pwc.covariance = cov.ravel().tolist()
    return pwc


def properties_msg(k: int, t_k_ns: int, frame_id: str, model_id: str, alignment: Any, out: Any,
                   belief: Any, pose: PoseWithCovariance) -> ObjectProperties:
    """Step k's message: `out` the CMLF filter's step output, `belief` the belief tracker's (None:
    the read-out is published), `alignment` the model's property names and units (None: none)."""
    msg = ObjectProperties()
    msg.header.stamp = ns_to_stamp(t_k_ns)
    msg.header.frame_id = frame_id
    msg.step = int(k)
    msg.model_id = model_id
    means, stds = (out.property_mean, out.property_std) if belief is None else (belief.mean, belief.std)
    names, units = (alignment.names, alignment.units) if alignment is not None else ((), ())
    for name, unit, mean, std in zip(names, units, () if means is None else means, () if stds is None else stds):
        msg.properties.append(PropertyEstimate(name=name, unit=unit, mean=float(mean), std=float(std)))
    msg.pose = pose
    msg.visual_latent_mean = out.visual_latent_mean.astype(np.float32).tolist()
    msg.visual_latent_var = out.visual_latent_var.astype(np.float32).tolist()
    msg.tactile_latent_mean = out.tactile_latent_mean.astype(np.float32).tolist()
    msg.tactile_latent_var = out.tactile_latent_var.astype(np.float32).tolist()
    msg.visual_observed = bool(out.visual_observed)
    msg.tactile_observed = bool(out.tactile_observed)
    # the published belief's prior weights say how much the look's prior still counts
    src = out if belief is None else belief
    msg.v2t_prior_weight = float(src.v2t_prior_weight)
    msg.t2v_prior_weight = float(src.t2v_prior_weight)
    return msg
