"""`watch`: the live belief table, its formatting (core.belief_table) and the executable against filter_node."""
from __future__ import annotations

import subprocess

import pytest
from cmlf_msgs.msg import InteractionAction
from test_filter_node import (N_STEPS, T0, action_msg, model_dir, observations, ros, running_filter,  # noqa: F401
                              spin_until, tactile_msg, visual_msg)

from cmlf_ros.core.belief_table import BeliefTable, LiveBeliefPrinter
from cmlf_ros.core.step_grid import step_time_ns

NAMES = ("shape", "size", "stiffness")
UNITS = ("class", "m", "Pa")


def test_row_shows_mean_and_std_in_display_units():
    t = BeliefTable(NAMES, UNITS)
    assert t.header().split() == ["step", "obs", "shape", "[class]", "size", "[m]", "stiffness", "[kPa]"]
    row = t.row(7, True, False, [2.31, 0.1512, 14500.0], [1.2, 0.012, 3200.0])
    assert row.split() == ["7", "V-", "2.31", "±", "1.2", "0.151", "±", "0.012", "14.5", "±", "3.2"]
    # columns line up with the header
    assert len(row) == len(t.header())


def test_row_with_the_wrong_number_of_values_says_so():
    with pytest.raises(ValueError, match="step 3: 2 means and 3 stds for 3 properties"):
        BeliefTable(NAMES, UNITS).row(3, True, True, [1.0, 2.0], [0.1, 0.2, 0.3])


def test_printer_starts_a_table_per_episode():
    p = LiveBeliefPrinter()
    args = (NAMES, UNITS, [1.0, 0.1, 9000.0], [0.5, 0.01, 1000.0], True, True)
    first = p.lines(0, "cmlf_w-cm", *args)
    assert first[0] == "episode 1, model cmlf_w-cm" and first[1].startswith("step  obs")
    assert len(first) == 3 and first[2].split()[:2] == ["0", "VT"]
    assert len(p.lines(1, "cmlf_w-cm", *args)) == 1          # same episode: the row only
    again = p.lines(0, "cmlf_w-cm", *args)                     # the filter restarted at step 0
    assert again[:2] == ["", "episode 2, model cmlf_w-cm"] and len(again) == 4
    assert (p.episodes, p.beliefs) == (2, 3)


def test_watch_prints_the_beliefs_filter_node_publishes(model_dir, ros):  # noqa: F811
    node, ex = ros
    # watch first, so that filter_node finds it in the graph when it starts (a volatile topic:
    # what is published before the two have matched is not delivered to watch)
    watch = subprocess.Popen(["ros2", "run", "cmlf_ros", "watch", "--count", str(N_STEPS), "--timeout", "90"],
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert spin_until(ex, lambda: node.count_subscribers("/object_properties") >= 1, 30), "watch did not subscribe"
    with running_filter(model_dir, node, ex) as (got, pv, pt, pa, _):
        try:
            assert spin_until(ex, lambda: node.count_publishers("/object_properties") > 0, 10)
            spin_until(ex, lambda: False, 1.0)   # discovery between filter_node and watch settles
            vis, tac, act = observations(3)
            pa.publish(action_msg(T0, act[0], InteractionAction.PALPATION))
            for k in range(N_STEPS):
                pa.publish(action_msg(step_time_ns(T0, k) if k else T0 + 1, act[k], InteractionAction.PALPATION))
                pt.publish(tactile_msg(k, tac[k]))
                pv.publish(visual_msg(k, vis[k]))
            assert spin_until(ex, lambda: len(got) >= N_STEPS, 30), f"got {len(got)} of {N_STEPS}"
            try:
                out, _ = watch.communicate(timeout=30)
            except subprocess.TimeoutExpired:
                watch.kill()
                out, _ = watch.communicate()
                raise AssertionError(f"watch did not print {N_STEPS} beliefs:\n{out}") from None
        finally:
            if watch.poll() is None:
                watch.kill()
                watch.communicate()
    assert watch.returncode == 0, out
    lines = out.splitlines()
    assert lines[0] == "watching /object_properties (Ctrl-C to stop)"
    assert lines[1] == "episode 1, model tiny-w-cm"
    names = tuple(p.name for p in got[0].properties)
    table = BeliefTable(names, tuple(p.unit for p in got[0].properties))
    assert lines[2] == table.header()
    expected = [table.row(m.step, m.visual_observed, m.tactile_observed, [p.mean for p in m.properties],
                          [p.std for p in m.properties]) for m in got]
    assert lines[3:] == expected


def test_watch_without_a_publisher_gives_up_after_its_timeout():
    out = subprocess.run(["ros2", "run", "cmlf_ros", "watch", "--topic", "/no_beliefs_here", "--timeout", "1"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 1
    assert "watch: no belief on /no_beliefs_here within 1 s" in out.stderr
    assert "Traceback" not in out.stderr
