"""When a step may be released, and when a stream has begun a new episode (ROS-free).

The rule, used by the mask projector, the tactile restructurer and the filter's step pairing
(``core.step_sync``): **step k is released once every stream it needs has passed t_k or gone
quiet.**

- A stream has *passed* t_k once it delivered a message stamped at or after t_k plus that
  stream's lookahead (``lookahead_ns``), or once it moved on to a later epoch (below): a
  stream delivers in stamp order, so nothing of this epoch at or before t_k will follow.
- A stream has *gone quiet* when nothing arrived on it for ``timeout_s`` of the receive
  clock (normally wall time), counted from the later of the step becoming due (``since_s``)
  and the stream's last arrival. A stream still delivering is working through a backlog
  (max-rate replay), not dead, so it is waited for.

Epochs: time never goes back within one recording, so a stamp more than
``back_tolerance_ns`` before the newest stamp of its stream starts a new *epoch* of that
stream: a new bag, a replay ``--loop``, a restarted simulation. Streams of one node move to
the new epoch one by one (topics arrive out of step with each other); :class:`EpisodeEpochs`
holds the messages of streams that are ahead until the node has finished the old episode,
so that a new episode starts clean with nothing carried over and the old one loses nothing.
"""
from __future__ import annotations

from typing import Any, Iterable, Mapping

from .step_grid import NS_PER_S

# Stamps may jitter backwards this much within one stream (header stamps vs arrival order)
# without starting a new epoch.
BACK_TOLERANCE_NS = NS_PER_S


class StepGate:
    """Per-stream progress of the current epoch and the release rule of the module doc.

    ``streams``: the names of the streams a step needs; ``lookahead_ns``: per stream, how far
    past t_k it must reach (e.g. the tactile FIR half-length), default 0; ``optional``: streams
    a rig may not publish at all (/gripper/joint_states), waited for only once they delivered
    a message in this epoch, so that a rig without them pays no wait.
    """

    def __init__(self, streams: Iterable[str], timeout_s: float,
                 lookahead_ns: Mapping[str, int] | None = None, stream_timeout_s: Mapping[str, float] | None = None,
                 optional: Iterable[str] = ()):
        if timeout_s < 0:
            raise ValueError(f"timeout_s must be >= 0 s, got {timeout_s}")
        self.streams = tuple(streams)
        self.timeout_s = float(timeout_s)
        # per-stream quiet timeouts that differ from timeout_s: a sparse stream (actions sent only
        # on a phase change) is quiet for seconds by design, and is waited for only briefly
        self.stream_timeout_s = {k: float(v) for k, v in (stream_timeout_s or {}).items()}
        self.lookahead_ns = {s: int((lookahead_ns or {}).get(s, 0)) for s in self.streams}
        self.optional = frozenset(optional)
        self.reset()

    def reset(self) -> None:
        """Forget every stream's progress (a new episode epoch begins)."""
        self.newest: dict[str, int] = {}        # newest stamp per stream (ns)
        self.arrival: dict[str, float] = {}     # receive time of its last message (s)
        self.moved_on: set[str] = set()         # streams already delivering a later epoch

    def arrived(self, stream: str, stamp_ns: int, now_s: float) -> None:
        """A message of ``stream`` stamped ``stamp_ns`` arrived at ``now_s``."""
        stamp_ns = int(stamp_ns)
        old = self.newest.get(stream)
        self.newest[stream] = stamp_ns if old is None or stamp_ns > old else old
        self.arrival[stream] = float(now_s)

    def move_on(self, stream: str, now_s: float) -> None:
        """``stream`` started delivering a later epoch: it has passed every t_k of this one."""
        self.moved_on.add(stream)
        self.arrival[stream] = float(now_s)

    def passed(self, stream: str, t_ns: int) -> bool:
        if stream in self.moved_on:
            return True
        newest = self.newest.get(stream)
        return newest is not None and newest >= int(t_ns) + self.lookahead_ns.get(stream, 0)

    def behind(self, t_ns: int) -> list[str]:
        """The streams that have not passed ``t_ns`` yet (an optional one only once it delivered)."""
        return [s for s in self.streams if not self.passed(s, t_ns)
                and (s not in self.optional or s in self.newest)]

    def quiet(self, stream: str, since_s: float, now_s: float) -> bool:
        last = self.arrival.get(stream, since_s)
        return now_s - max(since_s, last) >= self.stream_timeout_s.get(stream, self.timeout_s)

    def releasable(self, t_ns: int, since_s: float, now_s: float) -> bool:
        """The rule: every stream passed ``t_ns`` or went quiet (the step is due since ``since_s``)."""
        return all(self.quiet(s, since_s, now_s) for s in self.behind(t_ns))


class EpisodeEpochs:
    """Which epoch each stream's messages belong to, and the messages held for the next one.

    ``classify(stream, stamp)`` returns ``"current"`` (process it), ``"next"`` (the stream
    went back in time: a later epoch; :meth:`hold` it until :meth:`advance`) or ``"stale"``
    (the node already moved past this stream's epoch: drop and count it). ``advance()``
    makes the next epoch current and returns the held messages that belong to it, in
    arrival order, for the caller to process as if they arrived now.
    """

    def __init__(self, back_tolerance_ns: int = BACK_TOLERANCE_NS, max_held: int = 100_000):
        self.back_tolerance_ns = int(back_tolerance_ns)
        self.max_held = int(max_held)
        self.epoch = 0                          # the node's current epoch
        self._stream_epoch: dict[str, int] = {}
        self._newest: dict[str, int] = {}
        self._held: list[tuple[int, Any]] = []
        self.overflow = 0                       # held messages dropped because the hold was full
        self.resets = 0

    def classify(self, stream: str, stamp_ns: int) -> str:
        stamp_ns = int(stamp_ns)
        newest = self._newest.get(stream)
        e = self._stream_epoch.get(stream, self.epoch)
        # A stream still in an epoch the node has left moves on at any step back: the
        # tolerance is for jitter within a running stream, and a sparse stream (a few
        # exploration clouds) may go back by less than it.
        lagging = e < self.epoch
        if newest is not None and (stamp_ns < newest - self.back_tolerance_ns or (lagging and stamp_ns < newest)):
            e += 1
            self._newest[stream] = stamp_ns
        elif newest is None or stamp_ns > newest:
            self._newest[stream] = stamp_ns
        self._stream_epoch[stream] = e
        return "current" if e == self.epoch else ("next" if e > self.epoch else "stale")

    def stream_epoch(self, stream: str) -> int:
        return self._stream_epoch.get(stream, self.epoch)

    def ahead(self, stream: str) -> bool:
        """``stream`` already delivers a later epoch than the current one."""
        return self.stream_epoch(stream) > self.epoch

    @property
    def pending(self) -> bool:
        """Some stream is ahead: the node has an episode epoch to move to."""
        return any(e > self.epoch for e in self._stream_epoch.values())

    def hold(self, stream: str, item: Any) -> bool:
        """Keep ``item`` (of a stream that is ahead) for its epoch; False if the hold is full."""
        if len(self._held) >= self.max_held:
            self.overflow += 1
            return False
        self._held.append((self._stream_epoch[stream], item))
        return True

    @property
    def held(self) -> int:
        return len(self._held)

    def advance(self) -> list[Any]:
        """Make the next epoch current; the items held for it, in arrival order."""
        self.epoch += 1
        self.resets += 1
        out = [item for e, item in self._held if e == self.epoch]
        self._held = [(e, item) for e, item in self._held if e > self.epoch]
        return out
