"""tactile_restructurer_node: 2 × 600 Hz TactileSensorState -> /cmlf/tactile_obs at each step t_k.

Thin adapter over core.tactile_restructure.TactileRestructurer (the same code the dataset
builder runs in batch). Its parameters are declared in nodes.tactile_restructurer_params, its
raw messages decoded by nodes.tactile_decoder.

Subscribes (sensor-data QoS, raw CDR bytes decoded with a cached numpy offset table —
several times cheaper than typed deserialisation of the 9 nested pillars)
  /tactile/left/state, /tactile/right/state   cmlf_msgs/TactileSensorState
    or, with tactile_layout:=papillarray, the PapillArray driver's SensorState on
  /hub_0/sensor_0, /hub_0/sensor_1            papillarray_ros2_v2/SensorState (nodes.papillarray_input)
  /gripper/action                             cmlf_msgs/InteractionAction (step grid)
Publishes
  /cmlf/tactile_obs   cmlf_msgs/TactileObservation, stamp t_k, window (t_k - 1/3 s, t_k]
  /diagnostics        received / dropped (stamp gaps) / repaired (gap-filled) / rejected

A window is published as soon as both sensors delivered a sample at or beyond
t_k + lookahead (the FIR half-length, 23 ms), or after `step_timeout_s` of node time if a
sensor stays silent. Spins on the EventsExecutor (never the multi-threaded one).

Episodes: a sensor or action stream whose stamps go back in time (a new bag, a replay
--loop) delivers a new episode epoch (``core.step_gate.EpisodeEpochs``); its messages are
held until every window of the current episode is out, then the sample rings and the step
grid are reset and the held messages processed. Each reset is logged and counted
(``episode_resets``); late messages of a finished epoch are counted as ``stale``. An episode whose
start was missed (its first action seen is not IDLE) is counted as ``missed_starts``.
"""
from __future__ import annotations

import gc
import struct
import time
from collections import deque

import numpy as np
from rclpy.node import Node

from cmlf_msgs.msg import InteractionAction, TactileObservation, TactileSensorState

from .. import cdr
from ..core.step_gate import EpisodeEpochs, StepGate
from ..core.step_grid import EpisodeTracker
from ..core.tactile_channels import CHANNEL_NAMES
from ..core.tactile_restructure import INPUT_PERIOD_NS, LOOKAHEAD_NS, TactileRestructurer, nominal_period_ns
from .conversions import stamp_to_ns
from .diagnostics import Diagnostics, ThrottledWarner
from .epoch_admission import EpochAdmission
from .papillarray_input import COUNTERS as PAPILLARRAY_COUNTERS
from .papillarray_input import PapillarrayInput, warn_about_vendor_topics
from .params import declare_parameters
from .qos import action_qos, input_qos, reliable_qos
from .runtime import create_wall_timer, run_node, set_realtime_priority, watch_clock_jumps
from .tactile_decoder import TactileCdrDecoder, decode_typed
from .tactile_restructurer_params import TACTILE_RESTRUCTURER_PARAMS

_I32U32 = struct.Struct("<iI")


class TactileRestructurerNode(EpochAdmission, Node):
    def __init__(self):
        super().__init__("tactile_restructurer_node")
        self.p = declare_parameters(self, TACTILE_RESTRUCTURER_PARAMS)
        self.diag = Diagnostics(self, counters=("received", "dropped", "repaired", "rejected", "windows",
                                                "episode_resets", "stale", "clock_jumps", "missed_starts",
                                                *PAPILLARRAY_COUNTERS))
        self.warn = ThrottledWarner(self)
        self._clock_jumps = watch_clock_jumps(self, self.diag)
        self.tracker = EpisodeTracker(num_steps=int(self.p.num_steps))
        self.pending: deque[tuple[int, int]] = deque()
        self.decoder = TactileCdrDecoder()
        # a window waits until both sensors passed t_k + lookahead, or went quiet (core.step_gate)
        self.gate = StepGate(("0", "1"), float(self.p.step_timeout_s), {"0": LOOKAHEAD_NS, "1": LOOKAHEAD_NS})
        self._init_epochs(EpisodeEpochs(max_held=int(self.p.buffer_s * 1200)))
        self._reset_samples()
        self.epochs_action_moved = False      # the action stream already delivers the next epoch
        self.last_action_ns = 0
        self.latency_ms: deque[float] = deque(maxlen=2000)  # publish - arrival of the sample that completed it
        self.arrival_wall: float | None = None
        self.names = list(CHANNEL_NAMES)
        self.pub = self.create_publisher(TactileObservation, self.p.output_topic, reliable_qos(100))
        self.writer = cdr.TactileObservationWriter(self.p.frame_id, self.names)
        self.diag.set_value("window_latency_p99_ms",
                            lambda: float(np.percentile(self.latency_ms, 99)) if self.latency_ms else float("nan"))
        qos = input_qos(bool(self.p.reliable_inputs), int(self.p.qos_depth))
        raw = bool(self.p.raw_decode)
        layout = str(self.p.tactile_layout)
        if layout == "papillarray":
            self.vendor = PapillarrayInput(self, (self.p.papillarray_left_topic, self.p.papillarray_right_topic), qos,
                                           self.diag, self.warn, self.on_vendor)
        elif layout != "cmlf":
            raise ValueError(f"tactile_layout {layout!r}: expected 'cmlf' or 'papillarray'")
        else:
            warn_about_vendor_topics(self, self.warn)
            for sid, topic in ((0, self.p.left_topic), (1, self.p.right_topic)):
                cb = (lambda m, s=sid: self.on_raw(s, m)) if raw else (lambda m, s=sid: self.on_typed(s, m))
                self.create_subscription(TactileSensorState, topic, cb, qos, raw=raw)
        self.create_subscription(InteractionAction, self.p.action_topic, self.on_action,
                                 action_qos(bool(self.p.reliable_inputs)))
        create_wall_timer(self, 0.05, self.on_timer)
        # Objects made so far (modules, the 60 s rings, the filter) never die: moving them out of
        # the collector's generations keeps its full passes, which run inside a sample callback
        # at 1200 samples/s, from walking them.
        gc.collect()
        gc.freeze()
        set_realtime_priority(self, int(self.p.realtime_priority))

    # ----------------------------------------------------------------- inputs
    # Raw samples are staged as they arrive (one stamp read each) and decoded in batches
    # when a window can be completed, the stage is full or the timer fires: per-sample
    # Python work is what limits max-rate replay at 1200 samples/s per episode second.
    # A small stage keeps the decode done inside the completing sample's callback short
    # (the window's latency); 64 samples already amortise the per-batch cost.
    STAGE_MAX = 64

    def _reset_samples(self) -> None:
        """The sample rings and everything derived from them (a new episode epoch)."""
        self.rs = TactileRestructurer(capacity=int(self.p.buffer_s * 600))
        self.last_stamp = [None, None]        # newest stamp pushed to the restructurer, per sensor
        self.newest = [-1, -1]                # newest stamp received (staged or pushed), per sensor
        self.stage: list[list[bytes]] = [[], []]
        self._need_ns = 0                     # both sensors past this stamp: a window may complete
        self.period_ns = [INPUT_PERIOD_NS, INPUT_PERIOD_NS]   # per sensor, from its recent stamps
        self.recent: list[deque[int]] = [deque(maxlen=64), deque(maxlen=64)]
        if getattr(self, "vendor", None) is not None:
            self.vendor.reset()

    # ----------------------------------------------------------------- episode epochs
    def _new_epoch_message(self, stream: str, stamp_ns: int) -> None:
        gate_stream = "0" if stream == "tactile0" else "1" if stream == "tactile1" else None
        if stream == "action" and not self.epochs_action_moved:
            self.epochs_action_moved = True
            self.get_logger().info(f"/gripper/action went back in time (stamp {stamp_ns} ns): a new episode "
                                   f"epoch; finishing the current episode first")
            if self.tracker.active:
                # the old episode gets no more actions: every step up to its last one is due
                _, ended = self.tracker.on_action(self.last_action_ns, InteractionAction.IDLE)
                self._enqueue(ended)
        elif gate_stream is not None and gate_stream not in self.gate.moved_on:
            self._flush()   # this sensor's samples of the old epoch go in first
            self.gate.move_on(gate_stream, time.monotonic())

    def _episode_out(self) -> bool:
        """No window left to publish and no step to come."""
        return not self.pending and not self.tracker.active

    def _reset_epoch(self) -> str:
        self._reset_samples()
        self.gate.reset()
        self.epochs_action_moved = False
        return "sample rings and step grid"

    def _after_advance(self) -> None:
        self._emit_ready()

    def on_raw(self, sid: int, raw: bytes) -> None:
        if len(raw) < 12:
            self.diag.inc("received")
            self.diag.inc("rejected")
            self.warn.warn(f"decode{sid}", f"tactile sensor {sid}: undecodable message ({len(raw)} B)")
            return
        sec, nsec = _I32U32.unpack_from(raw, 4)
        stamp = sec * 1_000_000_000 + nsec
        if not self._admit(f"tactile{sid}", stamp, self.on_raw, sid, raw):
            return
        stage = self.stage[sid]
        stage.append(raw)
        if stamp > self.newest[sid]:
            self.newest[sid] = stamp
        now = time.monotonic()
        self.gate.arrived(str(sid), stamp, now)
        self.arrival_wall = now
        if len(stage) >= self.STAGE_MAX or min(self.newest) >= self._need_ns:
            self._emit_ready()

    def on_typed(self, sid: int, msg: TactileSensorState) -> None:
        self.diag.inc("received")
        if len(msg.pillars) != 9:
            self.diag.inc("rejected")
            self.warn.warn(f"pillars{sid}", f"tactile sensor {sid}: {len(msg.pillars)} pillars, expected 9")
            return
        stamp, msg_sid, sample = decode_typed(msg)
        if not self._admit(f"tactile{sid}", stamp, self.on_typed, sid, msg):
            return
        self._accept_sample(sid, stamp, msg_sid, sample)

    def on_vendor(self, sid: int, msg, stamp: int, sample: np.ndarray) -> None:
        """A PapillArray SensorState (nodes.papillarray_input), converted and re-stamped."""
        if not self._replaying:
            self.diag.inc("received")
        if not self._admit(f"tactile{sid}", stamp, self.on_vendor, sid, msg, stamp, sample):
            return
        self._accept_sample(sid, stamp, sid, sample)

    def _accept_sample(self, sid: int, stamp: int, msg_sid: int, sample: np.ndarray) -> None:
        """One decoded sample (33,) of sensor `sid` stamped `stamp` ns into the rings."""
        self.newest[sid] = max(self.newest[sid], stamp)
        self.arrival_wall = time.monotonic()
        self.gate.arrived(str(sid), stamp, self.arrival_wall)
        self._push(sid, np.array([stamp], np.int64), np.array([msg_sid]), sample[None])
        self._emit_ready()

    def _flush(self) -> None:
        """Decode the staged raw samples of both sensors and push them to the restructurer."""
        for sid in (0, 1):
            raws = self.stage[sid]
            if not raws:
                continue
            self.stage[sid] = []
            self.diag.inc("received", len(raws))
            got = self.decoder.decode_batch(raws)
            if got is None:  # a new layout or a bad message among them: one by one
                rows = []
                for raw in raws:
                    try:
                        rows.append(self.decoder.decode(raw))
                    except Exception as e:  # noqa: BLE001
                        self.diag.inc("rejected")
                        self.warn.warn(f"decode{sid}", f"tactile sensor {sid}: undecodable message ({e})")
                if not rows:
                    continue
                got = (np.array([r[0] for r in rows], np.int64), np.array([r[1] for r in rows]),
                       np.stack([r[2] for r in rows]))
            self._push(sid, *got)

    def _push(self, sid: int, stamps: np.ndarray, sids: np.ndarray, samples: np.ndarray) -> None:
        """Samples of one sensor in arrival order: (n,) ns, (n,) sensor_id fields, (n, 33)."""
        if (sids != sid).any():
            self.warn.warn(f"sid{sid}", f"sensor_id {int(sids[sids != sid][0])} on the topic of sensor {sid}; "
                                        f"using the topic")
        bad = ~np.isfinite(samples).all(axis=1)
        if bad.any():
            self.warn.warn(f"nan{sid}", f"tactile sensor {sid}: {int(bad.sum())} samples with non-finite values "
                                        f"(first at {int(stamps[bad][0])} ns): gap-filled")
        # stamp gaps (dropped samples) between consecutive arrivals, as a stream of running maxima
        last = self.last_stamp[sid]
        seq = stamps if last is None else np.concatenate([[last], stamps])
        run = np.maximum.accumulate(seq)
        # the stream's own period (500 or 1000 Hz from the PapillArray driver, 600 from the simulator)
        rec = self.recent[sid]
        rec.extend(stamps.tolist())
        if len(rec) >= 8:
            self.period_ns[sid] = nominal_period_ns(np.fromiter(rec, np.int64, len(rec)), self.period_ns[sid])
        gaps = np.rint((seq[1:] - run[:-1]) / self.period_ns[sid]).astype(np.int64) - 1
        dropped = int(gaps[gaps > 0].sum())
        if dropped:
            self.diag.inc("dropped", dropped)
        self.last_stamp[sid] = int(run[-1])
        self.rs.push_many(sid, stamps, samples)

    def on_action(self, msg: InteractionAction) -> None:
        stamp = stamp_to_ns(msg.header.stamp)
        if not self._admit("action", stamp, self.on_action, msg):
            self._emit_ready()
            return
        self.last_action_ns = stamp
        self._check_start(int(msg.phase), stamp)
        ev, ended = self.tracker.on_action(stamp, int(msg.phase))
        self._enqueue(ended)
        if ev == "start":
            self.get_logger().info(f"episode {self.tracker.episode}: t0 = {stamp} ns")
        # An action within an episode changes no window: flushing the stage here (30 Hz, between
        # the samples at max-rate replay) would cut the decode batches to ~20 samples.
        if ev is not None or min(self.newest) >= self._need_ns:
            self._emit_ready()

    def on_timer(self) -> None:
        self._emit_ready()

    def _enqueue(self, steps) -> None:
        now = time.monotonic()
        for k, t_k in steps:
            self.pending.append((k, t_k, now))

    # ----------------------------------------------------------------- output
    def _emit_ready(self) -> None:
        self._flush()
        try:
            self._emit_windows()
        finally:
            self._need_ns = self._next_need_ns()
        self._maybe_advance()

    def _next_need_ns(self) -> int:
        """Stamp both sensors must pass before the next window can complete (on_raw flushes then)."""
        if self.pending:
            return self.pending[0][1] + LOOKAHEAD_NS
        if self.tracker.active and self.tracker.next_k < self.tracker.num_steps:
            return self.tracker.step_time(self.tracker.next_k) + LOOKAHEAD_NS
        return 2**62  # no step to come: the stage is flushed when full or by the timer

    def _emit_windows(self) -> None:
        newest = max((v for v in self.last_stamp if v is not None), default=None)
        if newest is not None and self.tracker.active:
            # steps whose end t_k has been reached by the sensor stamps
            self._enqueue(self.tracker.due_steps(newest))
        while self.pending:
            k, t_k, since = self.pending[0]
            w = self.rs.window(t_k)
            if w is None:
                # A sensor that has not reached t_k + lookahead yet is given up only once it has
                # been quiet for the timeout: one still delivering is working through a backlog
                # (max-rate replay), not dead; one delivering the next epoch has passed (core.step_gate).
                self.gate.timeout_s = float(self.p.step_timeout_s)
                if not self.gate.releasable(t_k, since, time.monotonic()):
                    return
                w = self.rs.window(t_k, force=True)
                self.warn.warn("timeout", f"step {k}: tactile input incomplete after the step timeout; window "
                                          f"published with {w.missing_samples} gap-filled samples")
            self.pending.popleft()
            self.publish(k, t_k, w)
            if self.arrival_wall is not None:
                self.latency_ms.append((time.monotonic() - self.arrival_wall) * 1e3)

    def publish(self, k: int, t_k: int, w) -> None:
        if self.writer.frame_id != self.p.frame_id:
            self.writer = cdr.TactileObservationWriter(self.p.frame_id, self.names)
        # pre-serialized (the 80 channel names encoded once): the window's latency
        self.pub.publish(self.writer.serialize(t_k, w.window_start_ns, w.data, int(w.missing_samples)))
        self.diag.inc("windows")
        self.diag.inc("repaired", int(w.missing_samples))
        self.diag.set_value("last_step", k)


def main(args=None):
    return run_node(TactileRestructurerNode, args, executor="events")


if __name__ == "__main__":
    raise SystemExit(main())
