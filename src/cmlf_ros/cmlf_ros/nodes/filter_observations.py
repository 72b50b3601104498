"""The observations the filter node pairs per step (``nodes.filter_node``), from their messages:
/cmlf/visual_obs (the mask projector's) and /cmlf/tactile_obs (the tactile restructurer's)."""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
from cmlf_msgs.msg import TactileObservation, VisualObservation

from ..core.tactile_restructure import WINDOW_INPUT_SAMPLES
from .arrays import image_to_numpy


class VisualStep(NamedTuple):
    """One step's visual input as it travels through the step pairing: the observation (2, H, W)
    float32 [gray, depth m] and the frame's scene reference grays (2,) float32 [low, high]."""

    obs: np.ndarray
    reference: np.ndarray


def visual_arrays(msg: VisualObservation) -> VisualStep:
    """The :class:`VisualStep` of a valid /cmlf/visual_obs; arrays.ImageFormatError when an
    image is not 32FC1."""
    gray = image_to_numpy(msg.gray, expected=("32FC1",))
    depth = image_to_numpy(msg.depth, expected=("32FC1",))
    refs = np.array([msg.reference_low_gray, msg.reference_high_gray], np.float32)
    return VisualStep(np.stack([gray, depth]).astype(np.float32), refs)


def tactile_array(msg: TactileObservation) -> tuple[np.ndarray | None, str | None]:
    """(window (rows, cols) float32, None when nothing was observed; what is wrong with the
    message, None if nothing). A window without a sample of either sensor observed nothing."""
    n = int(msg.rows) * int(msg.cols)
    if len(msg.data) != n:
        return None, f"data has {len(msg.data)} values, rows*cols = {msg.rows}*{msg.cols} = {n}"
    if msg.missing_samples >= 2 * WINDOW_INPUT_SAMPLES:
        return None, None
    return np.asarray(msg.data, dtype=np.float32).reshape(int(msg.rows), int(msg.cols)), None
