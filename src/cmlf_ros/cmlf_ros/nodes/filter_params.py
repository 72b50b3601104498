"""The filter node's parameters (``nodes.filter_node``), declared with descriptors."""
from __future__ import annotations

from .params import RELIABLE_INPUTS_PARAM, WIDTH_JOINT_PARAMS, Param

FILTER_PARAMS: dict[str, Param] = {
    "model": Param("", "model directory (config.json, weights.pt, alignment.npz); "
                       "empty = the default model shipped in models/"),
    "cross_modal": Param(True, "use the cross-modal prior connections (w-cm models only)"),
    "threads": Param(1, "torch CPU threads for the filter step", min=1, max=64),
    "step_timeout": Param(1.0, "seconds (wall) to wait for the second modality of a step "
                               "before stepping predict-only for it", min=0.01, max=60.0),
    "action_wait_s": Param(0.05, "seconds (wall) a step whose observations are in waits for a "
                                 "/gripper/action stamped at or after t_k before it uses the latest "
                                 "action before t_k (a controller that publishes only on phase change)",
                           min=0.0, max=60.0),
    "num_steps": Param(99, "filter steps per episode (3 Hz)", min=1, max=10000),
    "frame_id": Param("world", "frame of the published belief and pose", read_only=True),
    "reliable_inputs": RELIABLE_INPUTS_PARAM,
    "belief": Param("sensing", "published belief: 'sensing' (evidence with the CMLF read-out as a "
                               "gated prior; needs the model's belief.npz) or 'paper' (the CMLF "
                               "read-out alone, as in the paper)", read_only=True),
    "release_open_margin_m": Param(0.003, "finger opening in PLACE that releases the object (m); "
                                          "as the mask projector's", min=0.0, max=0.1),
    **WIDTH_JOINT_PARAMS,
}
