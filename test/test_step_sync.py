"""Step pairing of the filter: exact stamp pairing, timeouts, order, actions."""
from __future__ import annotations

import numpy as np
import pytest

from cmlf_ros.core.step_grid import step_time_ns
from cmlf_ros.core.step_sync import StepSynchronizer

T0 = 1_700_000_000_000_000_000


def make(timeout=1.0):
    s = StepSynchronizer(timeout_s=timeout)
    s.start_episode(T0)
    return s


def test_pairs_by_exact_step_stamp_and_releases_in_order():
    s = make()
    # tactile for steps 0 and 1 arrive first, then vision for step 1, then for step 0
    assert s.add_tactile(step_time_ns(T0, 0), "t0", now_s=0.0)
    assert s.add_tactile(step_time_ns(T0, 1), "t1", now_s=0.0)
    assert s.add_visual(step_time_ns(T0, 1), "v1", now_s=0.1)
    assert s.ready(0.2) == []            # step 0 still waits for its vision
    assert s.add_visual(step_time_ns(T0, 0), "v0", now_s=0.3)
    out = s.ready(0.3)
    assert [(o.k, o.visual, o.tactile) for o in out] == [(0, "v0", "t0"), (1, "v1", "t1")]
    assert out[1].t_k_ns == step_time_ns(T0, 1)


def test_missing_modality_released_after_timeout_and_counted():
    s = make(timeout=0.5)
    s.add_tactile(step_time_ns(T0, 0), "t0", now_s=10.0)
    assert s.ready(10.4) == []
    out = s.ready(10.5)
    assert len(out) == 1 and out[0].visual is None and out[0].tactile == "t0"
    assert s.counters.visual_missing == 1 and s.counters.tactile_missing == 0
    # the vision arriving now is late and rejected, not silently used
    assert not s.add_visual(step_time_ns(T0, 0), "v0", now_s=10.6)
    assert s.counters.late == 1


def test_step_with_no_observation_at_all_is_released_when_later_steps_time_out():
    s = make(timeout=0.5)
    s.add_visual(step_time_ns(T0, 1), "v1", 0.0)
    s.add_tactile(step_time_ns(T0, 1), "t1", 0.0)
    assert s.ready(0.1) == []
    out = s.ready(0.6)
    assert [(o.k, o.visual, o.tactile) for o in out] == [(0, None, None), (1, "v1", "t1")]


def test_off_grid_and_duplicate_stamps_are_rejected():
    s = make()
    assert not s.add_visual(step_time_ns(T0, 2) + 50_000_000, "x", 0.0)   # 50 ms off the grid
    assert not s.add_visual(T0 - 333_333_333, "x", 0.0)                   # before t0
    assert s.add_visual(step_time_ns(T0, 2), "a", 0.0)
    assert not s.add_visual(step_time_ns(T0, 2), "b", 0.0)
    assert (s.counters.off_grid, s.counters.duplicate) == (2, 1)


def test_action_is_latest_at_or_before_t_k():
    s = make()
    s.add_action(T0 - 10, [0.1, 0.0, 0.0])
    s.add_action(step_time_ns(T0, 1), [0.2, 0.01, 0.0])
    s.add_action(step_time_ns(T0, 1) + 1, [0.3, 0.02, 0.5])
    np.testing.assert_allclose(s.action_at(step_time_ns(T0, 0)), [0.1, 0, 0])
    np.testing.assert_allclose(s.action_at(step_time_ns(T0, 1)), [0.2, 0.01, 0])
    s.add_visual(step_time_ns(T0, 1), "v", 0.0)
    s.add_tactile(step_time_ns(T0, 1), "t", 0.0)
    s.add_visual(step_time_ns(T0, 0), "v", 0.0)
    s.add_tactile(step_time_ns(T0, 0), "t", 0.0)
    out = s.ready(0.0)
    np.testing.assert_allclose(out[1].action, [0.2, 0.01, 0.0], rtol=1e-6)


def test_flush_releases_remaining_steps_and_new_episode_resets():
    s = make(timeout=100.0)
    s.add_visual(step_time_ns(T0, 0), "v0", 0.0)
    s.add_tactile(step_time_ns(T0, 2), "t2", 0.0)
    out = s.flush()
    assert [(o.k, o.visual, o.tactile) for o in out] == [(0, "v0", None), (1, None, None), (2, None, "t2")]
    s.start_episode(T0 + 60 * 10**9)
    assert s.next_step == 0
    assert s.step_of(T0 + 60 * 10**9) == 0


def test_rejects_nonpositive_timeout():
    with pytest.raises(ValueError, match="timeout_s"):
        StepSynchronizer(timeout_s=0)


def test_no_timeout_release_while_caller_was_busy():
    s = make(timeout=0.5)
    s.add_tactile(step_time_ns(T0, 0), "t0", now_s=0.0)
    assert s.ready(5.0, busy_until_s=4.8) == []          # busy until 4.8 s: clock restarts there
    s.add_visual(step_time_ns(T0, 0), "v0", now_s=5.1)   # the queued observation shows up
    out = s.ready(5.1, busy_until_s=4.8)
    assert [(o.visual, o.tactile) for o in out] == [("v0", "t0")]
    s.add_tactile(step_time_ns(T0, 1), "t1", now_s=5.1)
    assert s.ready(5.5, busy_until_s=5.2) == []
    assert len(s.ready(5.7, busy_until_s=5.2)) == 1


def test_backlogged_modality_is_waited_for_dead_one_given_up():
    s = make(timeout=0.5)
    s.add_tactile(step_time_ns(T0, 0), "t0", now_s=0.0)
    s.add_visual(step_time_ns(T0, 5), "v5", now_s=0.45)   # vision is delivering, just behind
    assert s.ready(0.6) == []                              # so step 0 still waits for its vision
    out = s.ready(1.0)                                     # vision quiet for 0.55 s: give up
    assert out[0].k == 0 and out[0].visual is None


def test_step_waits_for_the_action_stream_to_reach_t_k():
    """Both observations of step 1 are in, but the newest action is older than t_1: releasing
    now would use a stale action, so the step waits for the action (or the action timeout)."""
    s = StepSynchronizer(timeout_s=0.5)
    s.start_episode(T0)
    s.add_action(T0, [0.1, 0.0, 0.0], now_s=0.0)
    for k in (0, 1):
        s.add_visual(step_time_ns(T0, k), f"v{k}", 0.0)
        s.add_tactile(step_time_ns(T0, k), f"t{k}", 0.0)
    out = s.ready(0.1)
    assert [o.k for o in out] == [0]                      # step 0: an action at t_0 is known
    assert s.ready(0.2) == [] and s.counters.action_waits == 1
    s.add_action(step_time_ns(T0, 1), [0.2, 0.01, 0.0], now_s=0.25)
    out = s.ready(0.25)
    assert [o.k for o in out] == [1]
    np.testing.assert_allclose(out[0].action, [0.2, 0.01, 0.0])
    # an action stream that went quiet does not hold steps forever
    s.add_visual(step_time_ns(T0, 2), "v2", 0.3)
    s.add_tactile(step_time_ns(T0, 2), "t2", 0.3)
    assert s.ready(0.6) == []
    out = s.ready(0.8)                                    # actions quiet for 0.55 s > timeout
    assert [o.k for o in out] == [2] and s.counters.action_waits == 2
    np.testing.assert_allclose(out[0].action, [0.2, 0.01, 0.0])


def test_event_driven_actions_hold_a_step_at_most_action_wait_s():
    """A controller that publishes only on phase change: the newest action is seconds older
    than t_k. Each ready step waits action_wait_s from its first observation, then uses the
    latest action at or before t_k (counted as action_timeouts); a later action is not used."""
    s = StepSynchronizer(timeout_s=1.0, action_wait_s=0.05)
    s.start_episode(T0)
    s.add_action(T0, [0.08, 0.0, 0.0], now_s=0.0)                 # PALPATION, then silence
    s.add_visual(T0, "v0", 0.01)
    s.add_tactile(T0, "t0", 0.02)
    assert [o.k for o in s.ready(0.02)] == [0]                    # step 0 has its action
    released = []
    for k in range(1, 6):
        now = 0.4 * k
        s.add_visual(step_time_ns(T0, k), f"v{k}", now)
        s.add_tactile(step_time_ns(T0, k), f"t{k}", now + 0.01)
        assert s.ready(now + 0.04) == []                          # within the bound: held
        out = s.ready(now + 0.051)
        assert [o.k for o in out] == [k]
        released.append(out[0])
    assert s.counters.action_timeouts == 5
    s.add_action(step_time_ns(T0, 7) + 1, [0.05, 0.0, 0.0], now_s=2.5)   # after t_6: not its action
    s.add_visual(step_time_ns(T0, 6), "v6", 2.5)
    s.add_tactile(step_time_ns(T0, 6), "t6", 2.5)
    out = s.ready(2.5)
    assert [o.k for o in out] == [6]                              # the stream passed t_6: no wait
    np.testing.assert_allclose(out[0].action, [0.08, 0.0, 0.0])
    assert all(np.allclose(o.action, [0.08, 0.0, 0.0]) for o in released)
