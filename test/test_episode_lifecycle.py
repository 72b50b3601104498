"""Episodes in sequence through one set of running nodes.

The four nodes start once; bag after bag is replayed into them (every bundled bag has the
same stamps, so each new bag, and each --loop, sends every stream back in time). Each
episode must give 99 beliefs, both modalities at every step, equal to offline inference on
its bag within 1e-4 of each property's range, and every node must count the resets.
"""
from __future__ import annotations

from pathlib import Path

import pytest

from lifecycle_rig import NUM_STEPS, Rig, compare, describe

REPO = Path(__file__).resolve().parents[1]
BAG_A = REPO / "bags" / "hexagonal_prism_h175_t4__c05__r0"
BAG_B = REPO / "bags" / "cylinder_h120_t0__c05__r0"
MODEL = REPO / "models" / "cmlf_w-cm"
NODE_NAMES = ("superquadric_node", "mask_projector_node", "tactile_restructurer_node", "filter_node")


@pytest.fixture(scope="module")
def offline():
    from cmlf_ros.tools.infer_bag import infer_bag

    out = {}
    for bag in (BAG_A, BAG_B):
        belief, _, loaded = infer_bag(bag)
        out[bag] = belief
    a = loaded.alignment
    return out, a.ranges[:, 1] - a.ranges[:, 0]


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    r = Rig(tmp_path_factory.mktemp("lifecycle"))
    try:
        r.wait_up()
        yield r
    finally:
        codes = r.close()
        assert all(v == 0 for v in codes.values()), codes


def episode_problem(rig, offline, index: int, bag) -> str:
    """'' when episode `index` of the beliefs is complete and equal to offline on `bag`."""
    beliefs, ranges = offline
    eps = rig.collector.episodes()
    if index >= len(eps):
        return f"episode {index} ({bag.name}): no beliefs"
    ep = eps[index]
    dm, ds = compare(ep, beliefs[bag], ranges)
    if ep.steps != list(range(NUM_STEPS)) or not (ep.visual.all() and ep.tactile.all()) or max(dm, ds) > 1e-4:
        return (f"episode {index} ({bag.name}): {describe(ep)}; max |node - offline| / range: "
                f"mean {dm:.3g}, std {ds:.3g}")
    return ""


def check(rig, offline, first: int, expected: list) -> None:
    eps = rig.collector.episodes()[first:]
    problems = [episode_problem(rig, offline, first + i, bag) for i, bag in enumerate(expected) if bag is not None]
    if len(eps) != len(expected):
        problems.append(f"{len(eps)} episodes of beliefs, expected {len(expected)}: "
                        + "; ".join(describe(e) for e in eps))
    problems = [p for p in problems if p]
    assert not problems, "\n".join(problems) + "\n" + node_logs(rig)


def node_logs(rig) -> str:
    return "\n".join(f"--- {n}\n{rig.log(n)[-3000:]}" for n in NODE_NAMES)


def test_bags_in_sequence_at_max_rate(rig, offline):
    """A, A, A, B as four replays at max rate: a new bag every time."""
    first = len(rig.collector.episodes())
    bags = [BAG_A, BAG_A, BAG_A, BAG_B]
    for bag in bags:
        rig.play(bag, 0.0)
    check(rig, offline, first, bags)
    # every node saw three new episode epochs, and said so
    diag = rig.collector.diag
    for name in NODE_NAMES:
        assert int(diag[name]["episode_resets"]) >= 3, (name, diag[name])
        assert int(diag[name]["clock_jumps"]) >= 3, (name, diag[name])   # /clock went back with each bag
        assert "episode epoch" in rig.log(name), name


def test_loop_then_another_bag_at_1x(rig, offline):
    """A with --loop (two loops, then stopped) and B, at 1x, into the same nodes."""
    first = len(rig.collector.episodes())
    resets = int(rig.collector.diag["filter_node"]["episode_resets"])
    rig.play(BAG_A, 1.0, loops=2)
    rig.play(BAG_B, 1.0)
    eps = rig.collector.episodes()[first:]
    # The replay is stopped right after the second loop's last belief; a third loop cut off
    # there may have begun an episode, which is not compared.
    cut = len(eps) == 4 and len(eps[2].steps) < NUM_STEPS
    check(rig, offline, first, [BAG_A, BAG_A, None, BAG_B] if cut else [BAG_A, BAG_A, BAG_B])
    assert int(rig.collector.diag["filter_node"]["episode_resets"]) >= resets + 2
