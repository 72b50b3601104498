"""The interaction phases of an episode, as ``cmlf_msgs/InteractionAction.phase`` carries them
(ROS-free: the message's constants, for the code that must not import the message package).

An episode starts at the first non-IDLE action (palpation onset, t0) and runs
PALPATION -> GRASP -> LIFT -> ROTATE -> PLACE, then IDLE (docs/design.md section 5).
"""
from __future__ import annotations

IDLE, PALPATION, GRASP, LIFT, ROTATE, PLACE = 0, 1, 2, 3, 4, 5
PHASE_NAMES: tuple[str, ...] = ("IDLE", "PALPATION", "GRASP", "LIFT", "ROTATE", "PLACE")
