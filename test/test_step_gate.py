"""The step gate's release rule and the episode epochs of core.step_gate."""
from __future__ import annotations

import pytest

from cmlf_ros.core.step_gate import EpisodeEpochs, StepGate

S = 1_000_000_000
T = 1_760_000_000 * S


def test_step_waits_until_every_stream_passed_t_k():
    g = StepGate(("color", "depth"), timeout_s=0.5)
    g.arrived("color", T + 1, now_s=0.0)
    assert g.behind(T) == ["depth"]
    assert not g.releasable(T, since_s=0.0, now_s=0.1)
    g.arrived("depth", T, now_s=0.2)        # at t_k exactly counts as passed
    assert g.behind(T) == [] and g.releasable(T, since_s=0.0, now_s=0.2)


def test_a_stream_still_delivering_is_waited_for_a_quiet_one_given_up():
    g = StepGate(("color", "depth"), timeout_s=0.5)
    g.arrived("color", T + S, 0.0)
    g.arrived("depth", T - S, 0.0)
    # depth delivers (a backlog of old frames): no timeout while it keeps arriving
    for i in range(1, 10):
        g.arrived("depth", T - S + i, now_s=0.3 * i)
        assert not g.releasable(T, since_s=0.0, now_s=0.3 * i + 0.1)
    # then it goes quiet for the timeout, counted from its last arrival
    assert not g.releasable(T, since_s=0.0, now_s=2.7 + 0.49)
    assert g.releasable(T, since_s=0.0, now_s=2.7 + 0.5)


def test_quiet_time_counts_from_when_the_step_became_due():
    g = StepGate(("a",), timeout_s=1.0)
    g.arrived("a", T - S, now_s=0.0)       # long quiet already, but the step is only due at 5 s
    assert not g.releasable(T, since_s=5.0, now_s=5.5)
    assert g.releasable(T, since_s=5.0, now_s=6.0)
    # a stream that never delivered is quiet from `since`
    assert StepGate(("b",), 1.0).releasable(T, since_s=2.0, now_s=3.0)


def test_an_optional_stream_is_waited_for_only_once_it_delivered():
    g = StepGate(("color", "joint_states"), timeout_s=0.5, optional=("joint_states",))
    g.arrived("color", T, now_s=0.0)
    assert g.behind(T) == [] and g.releasable(T, since_s=0.0, now_s=0.0)   # a rig without it
    g.arrived("joint_states", T - S, now_s=0.1)
    assert g.behind(T) == ["joint_states"] and not g.releasable(T, since_s=0.0, now_s=0.2)
    g.arrived("joint_states", T, now_s=0.3)
    assert g.releasable(T, since_s=0.0, now_s=0.3)


def test_lookahead_and_a_stream_that_moved_on():
    g = StepGate(("0", "1"), timeout_s=10.0, lookahead_ns={"0": 23_000_000, "1": 23_000_000})
    g.arrived("0", T + 22_000_000, 0.0)
    g.arrived("1", T + 23_000_000, 0.0)
    assert g.behind(T) == ["0"]
    g.move_on("0", 0.1)                    # delivers a later epoch: passed every t_k of this one
    assert g.releasable(T, 0.0, 0.1) and g.releasable(T + 100 * S, 0.0, 0.1) is False
    g.reset()
    assert g.behind(T) == ["0", "1"] and not g.moved_on


def test_negative_timeout_is_an_error():
    with pytest.raises(ValueError, match="timeout_s"):
        StepGate(("a",), -1.0)


def test_epochs_from_stamps_going_back():
    e = EpisodeEpochs()
    assert e.classify("color", T) == "current"
    assert e.classify("color", T + 10 * S) == "current"
    assert e.classify("color", T + 10 * S - S // 2) == "current"   # jitter within the tolerance
    assert not e.pending
    # a replay --loop: color goes back first, the actions still deliver the old episode
    assert e.classify("color", T) == "next" and e.pending and e.ahead("color")
    assert e.hold("color", "c0")
    assert e.classify("action", T + 10 * S) == "current"
    assert e.classify("color", T + S // 3) == "next"
    assert e.hold("color", "c1")
    assert e.advance() == ["c0", "c1"] and e.epoch == 1 and e.resets == 1 and e.held == 0
    assert not e.pending
    # the action stream has not gone back yet: its old messages are stale now ...
    assert e.classify("action", T + 11 * S) == "stale"
    # ... and any step back (even less than the tolerance) moves a lagging stream on
    assert e.classify("action", T + 11 * S - 1) == "current"
    # a stream first seen now belongs to the current epoch
    assert e.classify("depth", T) == "current"


def test_epoch_hold_is_bounded():
    e = EpisodeEpochs(max_held=2)
    e.classify("a", T + 5 * S)
    e.classify("a", T)
    assert e.hold("a", 1) and e.hold("a", 2) and not e.hold("a", 3)
    assert e.overflow == 1 and e.advance() == [1, 2]
