"""Is a recorded episode complete? The rule the offline tools apply to a bag (ROS-free).

An episode starts at t0, the stamp of its first non-IDLE /gripper/action, and has
``NUM_STEPS`` (99) filter steps, fewer when the IDLE action that ends it comes before
t_98 (a short simulated episode): the steps with t_k at or before that IDLE, the front
end's rule (:func:`core.step_grid.steps_per_episode`). Its *readable part* ends at the
last message the reader could read (log time). The episode is complete when the readable
part reaches its ending IDLE, or step 98; otherwise the observations end at step K, the
number of steps whose t_k the readable part reaches.

:func:`check_episode_bag` applies the rule without decoding the episode (only
/gripper/action is deserialized; the other topics are read as raw bytes), so that a
dataset build can skip a damaged bag before it spends seconds decoding it.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.phases import IDLE
from ..core.step_grid import NUM_STEPS, step_index
from .errors import EpisodeBagError, EpisodeIncompleteError
from .reader import BagReader

__all__ = ["ACTION_TOPIC", "EpisodeCoverage", "check_episode_bag", "episode_coverage"]

ACTION_TOPIC = "/gripper/action"


@dataclass(frozen=True)
class EpisodeCoverage:
    """How much of an episode a bag's readable part holds.

    ``steps``: steps whose t_k the readable part reaches (K); ``expected``: steps of the
    episode (99, or fewer when its ending IDLE comes earlier); ``damage``: what the reader
    could not read (empty for an intact bag)."""

    steps: int
    expected: int
    damage: tuple[str, ...] = field(default=())

    @property
    def complete(self) -> bool:
        return self.steps >= self.expected

    def problem(self, path: str | Path) -> str:
        """One line naming the file and what is missing (for an incomplete episode)."""
        where = "before step 0" if self.steps == 0 else f"at step {self.steps}"
        text = f"{path}: episode incomplete: observations end {where} of {self.expected}"
        if self.damage:
            text += f" ({self.damage[0]}" + (f"; {len(self.damage) - 1} more" if len(self.damage) > 1 else "") + ")"
        return text

    def check(self, path: str | Path, allow_partial: bool = False) -> None:
        """EpisodeIncompleteError unless the episode is complete or ``allow_partial``."""
        if not self.complete and not allow_partial:
            raise EpisodeIncompleteError(self.problem(path))


def episode_coverage(action_stamps_ns, phases, last_read_ns: int | None, num_steps: int = NUM_STEPS,
                     damage: tuple[str, ...] = ()) -> EpisodeCoverage:
    """The rule of the module docstring. `action_stamps_ns`, `phases`: (n,) /gripper/action in
    recorded order; `last_read_ns`: log time of the last message read (None: nothing read)."""
    stamps = np.asarray(action_stamps_ns, np.int64)
    active = np.flatnonzero(np.asarray(phases) != IDLE)
    if active.size == 0 or last_read_ns is None:
        return EpisodeCoverage(0, num_steps, tuple(damage))
    first = int(active[0])
    t0 = int(stamps[first])
    idle_after = np.flatnonzero(np.asarray(phases)[first:] == IDLE)
    expected = num_steps
    if idle_after.size:
        t_end = int(stamps[first + int(idle_after[0])])
        expected = min(num_steps, step_index(t0, t_end) + 1)
        if last_read_ns >= t_end:
            return EpisodeCoverage(expected, expected, tuple(damage))
    steps = min(expected, step_index(t0, int(last_read_ns)) + 1)
    return EpisodeCoverage(max(0, steps), expected, tuple(damage))


def check_episode_bag(path: str | Path, topics: list[str] | None = None) -> EpisodeCoverage:
    """Coverage of the episode in the bag at `path`, reading `topics` (default: all) raw and
    decoding only /gripper/action. BagError if the bag cannot be opened, EpisodeBagError if it
    has no usable /gripper/action."""
    from .typestore import typestore

    store = typestore()
    with BagReader(path) as bag:
        info = bag.topics.get(ACTION_TOPIC)
        if info is None:
            raise EpisodeBagError(f"{path}: episode bag lacks {ACTION_TOPIC} (actions)")
        if info.msgtype not in store.types:
            raise EpisodeBagError(f"{path}: {ACTION_TOPIC} has type {info.msgtype}, expected "
                                  "cmlf_msgs/msg/InteractionAction")
        keep = [t for t in (topics or list(bag.topics)) if t in bag.topics]
        stamps, phases, last = [], [], None
        bad = 0
        for topic, t, raw in bag.messages(topics=keep):
            last = t if last is None else max(last, t)
            if topic != ACTION_TOPIC:
                continue
            try:
                msg = store.deserialize_cdr(raw, info.msgtype)
            except Exception:  # noqa: BLE001 - any decode failure of a damaged message
                bad += 1
                continue
            stamps.append(int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec))
            phases.append(int(msg.phase))
        damage = [str(s) for s in bag.skipped]
        if bad:
            damage.append(f"{ACTION_TOPIC}: {bad} malformed messages")
    return episode_coverage(stamps, phases, last, damage=tuple(damage))
