"""The tactile restructurer's parameters (``nodes.tactile_restructurer_node``), declared with
descriptors."""
from __future__ import annotations

from ..core.papillarray import DEFAULT_TOPICS as PAPILLARRAY_TOPICS
from ..core.step_grid import NUM_STEPS
from .params import RELIABLE_INPUTS_PARAM, Param

TACTILE_RESTRUCTURER_PARAMS: dict[str, Param] = {
    "left_topic": Param("/tactile/left/state", "left sensor (s0)", read_only=True),
    "right_topic": Param("/tactile/right/state", "right sensor (s1)", read_only=True),
    "tactile_layout": Param("cmlf", "input message layout: 'cmlf' (cmlf_msgs/TactileSensorState on left_topic, "
                                    "right_topic) or 'papillarray' (the PapillArray driver's SensorState on "
                                    "papillarray_left_topic, papillarray_right_topic)", read_only=True,
                            additional_constraints="cmlf or papillarray"),
    "papillarray_left_topic": Param(PAPILLARRAY_TOPICS[0], "SensorState topic of the left sensor (s0)",
                                    read_only=True),
    "papillarray_right_topic": Param(PAPILLARRAY_TOPICS[1], "SensorState topic of the right sensor (s1)",
                                     read_only=True),
    "action_topic": Param("/gripper/action", "gripper actions (step grid)", read_only=True),
    "output_topic": Param("/cmlf/tactile_obs", "tactile observations", read_only=True),
    "raw_decode": Param(True, "subscribe raw CDR and decode with the fast decoder", read_only=True),
    "qos_depth": Param(10000, "subscription queue depth", min=1, max=100000, read_only=True),
    "reliable_inputs": RELIABLE_INPUTS_PARAM,
    "step_timeout_s": Param(0.5, "publish a window with what arrived this long after t_k + lookahead (s)",
                            min=0.0, max=30.0),
    "num_steps": Param(NUM_STEPS, "steps per episode", min=1, max=100000),
    "buffer_s": Param(60.0, "per-sensor ring buffer length (s of samples; covers one sensor running ahead "
                            "of the other at max-rate replay)", min=0.5, max=600.0, read_only=True),
    "frame_id": Param("tool0", "frame_id of the published observations (gripper tool frame)"),
    "realtime_priority": Param(0, "SCHED_RR priority (1-99) for the node's threads, so that a window "
                                  "is not delayed by other processes' time slices; 0 = normal "
                                  "scheduling (needs CAP_SYS_NICE or an rtprio limit)",
                               min=0, max=99, read_only=True),
}
