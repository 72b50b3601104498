"""Open a recorded bag and iterate its raw messages in time order (ROS-free).

Accepted inputs: a rosbag2 directory (``metadata.yaml`` + storage files), a single
``.mcap`` file or a single ``.db3`` file. Messages are yielded as
``(topic, stamp_ns, raw_cdr_bytes)``; the bytes go to ``Publisher.publish`` unchanged.

A bag in one indexed MCAP file (what rosbag2 and rosbags write) is read chunk by chunk by
:mod:`.mcap_chunks`: the same messages in the same order as rosbags, for about half the CPU
(the replay's reader thread competes with the nodes for the cores). Everything else, and
every bag when ``CMLF_MCAP_READER=rosbags`` is set, is read by rosbags.

Errors are specific (all derive from :class:`BagError`):

* :class:`BagNotFoundError` - the path does not exist (also a ``FileNotFoundError``);
* :class:`BagFormatError`   - not a bag we can read (unknown suffix, empty folder,
  non-CDR serialization);
* :class:`BagCorruptError`  - the file is damaged and nothing at all could be read.

A damaged file that is partly readable is *played as far as it goes*: a truncated
MCAP (no footer / summary, cut inside a chunk) falls back to a sequential record
scan with the ``mcap`` library, a rosbag2 directory whose ``metadata.yaml`` is missing
or broken falls back to its storage files, and an error in the middle of
iteration ends that source. Every such event is appended to
:attr:`BagReader.skipped`, so a caller can list what was not played. Nothing here
blocks on anything but file reads, so it never hangs.
"""
from __future__ import annotations

import fnmatch
import heapq
import logging
import os
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rosbags.interfaces import Qos
from rosbags.rosbag2 import Reader, ReaderError
from rosbags.rosbag2.metadata import parse_qos

from .errors import BagCorruptError, BagError, BagFormatError, BagNotFoundError
from .mcap_chunks import ChunkPlan, chunk_plan, iter_messages

LOG = logging.getLogger(__name__)

__all__ = [
    "BagCorruptError",
    "BagError",
    "BagFormatError",
    "BagNotFoundError",
    "BagReader",
    "ProcessPrefetch",
    "QosProfile",
    "Skipped",
    "apply_qos_override",
    "load_qos_overrides",
    "TopicInfo",
    "replay_qos",
    "select_topics",
]


# --------------------------------------------------------------------------- QoS
_RELIABILITY = {0: "system_default", 1: "reliable", 2: "best_effort", 3: "unknown", 4: "best_available"}
_DURABILITY = {0: "system_default", 1: "transient_local", 2: "volatile", 3: "unknown", 4: "best_available"}
_HISTORY = {0: "system_default", 1: "keep_last", 2: "keep_all", 3: "unknown"}


def _enum_name(value: Any, table: dict[int, str]) -> str:
    if hasattr(value, "value"):  # an Enum (rosbags or rclpy)
        value = value.value
    if isinstance(value, int):
        return table.get(value, "unknown")
    return str(value).strip().lower()


@dataclass(frozen=True)
class QosProfile:
    """The parts of a recorded QoS profile that matter for replay."""

    reliability: str = "reliable"  # reliable | best_effort | system_default | ...
    durability: str = "volatile"  # volatile | transient_local | system_default | ...
    history: str = "keep_last"  # keep_last | keep_all | system_default
    depth: int = 10

    @property
    def latched(self) -> bool:
        return self.durability == "transient_local"

    @property
    def reliable(self) -> bool:
        return self.reliability != "best_effort"

    @classmethod
    def from_rosbags(cls, qos: Qos) -> QosProfile:
        return cls(
            reliability=_enum_name(qos.reliability, _RELIABILITY),
            durability=_enum_name(qos.durability, _DURABILITY),
            history=_enum_name(qos.history, _HISTORY),
            depth=int(qos.depth or 0),
        )

    @classmethod
    def from_mapping(cls, item: dict) -> QosProfile:
        return cls(
            reliability=_enum_name(item.get("reliability", 0), _RELIABILITY),
            durability=_enum_name(item.get("durability", 0), _DURABILITY),
            history=_enum_name(item.get("history", 0), _HISTORY),
            depth=int(item.get("depth", 0) or 0),
        )

    @classmethod
    def parse(cls, obj: Any) -> list[QosProfile]:
        """Offered profiles from a rosbags list of ``Qos``, a list of dicts or the YAML
        string that rosbag2 writes (metadata.yaml, MCAP channel metadata)."""
        if not obj:
            return []
        if isinstance(obj, str):
            try:
                obj = parse_qos(obj)
            except Exception:  # noqa: BLE001 - a broken QoS string must not stop replay
                LOG.warning("could not parse offered_qos_profiles %r", obj[:200])
                return []
        out = []
        for item in obj:
            if isinstance(item, Qos):
                out.append(cls.from_rosbags(item))
            elif isinstance(item, dict):
                out.append(cls.from_mapping(item))
            elif isinstance(item, QosProfile):
                out.append(item)
        return out


def replay_qos(offered: Sequence[QosProfile], min_depth: int = 1) -> QosProfile:
    """One profile to offer when replaying a topic recorded with ``offered`` profiles
    (rosbag2's adaptation rule): reliable unless some publisher was best effort,
    transient local only when every publisher was (otherwise volatile); keep-last
    with the largest recorded depth, at least ``min_depth``."""
    if not offered:
        return QosProfile(depth=max(10, min_depth))
    reliability = "best_effort" if any(p.reliability == "best_effort" for p in offered) else "reliable"
    durability = "transient_local" if all(p.latched for p in offered) else "volatile"
    depth = max([p.depth for p in offered] + [1, min_depth])
    return QosProfile(reliability=reliability, durability=durability, history="keep_last", depth=depth)


def load_qos_overrides(path: str | Path) -> dict[str, dict]:
    """QoS overrides in rosbag2's ``--qos-profile-overrides-path`` format: a YAML mapping
    ``topic -> {reliability, durability, history, depth}`` (any subset; strings or ints).
    Topic keys may be shell globs."""
    import yaml

    try:
        doc = yaml.safe_load(Path(path).read_text()) or {}
    except FileNotFoundError:
        raise BagError(f"QoS overrides file not found: {path}") from None
    except yaml.YAMLError as exc:
        raise BagError(f"QoS overrides file {path}: invalid YAML: {exc}") from None
    if not isinstance(doc, dict) or not all(isinstance(v, dict) for v in doc.values()):
        raise BagError(f"QoS overrides file {path}: expected 'topic: {{reliability: ..., depth: ...}}' entries")
    return doc


def apply_qos_override(q: QosProfile, override: dict) -> QosProfile:
    """``q`` with the fields given in ``override`` (rosbag2 override names) replaced."""
    return QosProfile(
        reliability=_enum_name(override["reliability"], _RELIABILITY) if "reliability" in override else q.reliability,
        durability=_enum_name(override["durability"], _DURABILITY) if "durability" in override else q.durability,
        history=_enum_name(override["history"], _HISTORY) if "history" in override else q.history,
        depth=int(override["depth"]) if "depth" in override else q.depth,
    )


# --------------------------------------------------------------------------- topics
@dataclass
class TopicInfo:
    name: str
    msgtype: str  # e.g. "sensor_msgs/msg/Image"
    count: int = 0
    qos: list[QosProfile] = field(default_factory=list)
    serialization_format: str = "cdr"

    @property
    def latched(self) -> bool:
        return bool(self.qos) and all(p.latched for p in self.qos)


@dataclass(frozen=True)
class Skipped:
    """Something that was not (or not completely) played, and why."""

    what: str  # a topic name, a file, or "messages"
    reason: str

    def __str__(self) -> str:
        return f"{self.what}: {self.reason}"


def _matches(name: str, patterns: Iterable[str]) -> bool:
    return any(name == p or fnmatch.fnmatchcase(name, p) for p in patterns)


def select_topics(
    names: Iterable[str], include: Sequence[str] | None = None, exclude: Sequence[str] | None = None
) -> list[str]:
    """Topic names kept by an include list (exact names or shell globs; empty/None = all)
    and an exclude list."""
    out = []
    for n in names:
        if include and not _matches(n, include):
            continue
        if exclude and _matches(n, exclude):
            continue
        out.append(n)
    return out


# --------------------------------------------------------------------------- sources
def _single_mcap_file(path: Path, reader: Reader) -> Path | None:
    """The one .mcap file holding the bag at `path` (a .mcap file, or a rosbag2 directory
    whose metadata names one .mcap file and no per-message or per-file compression)."""
    if path.is_file():
        return path if path.suffix == ".mcap" else None
    try:
        if reader.compression_mode or reader.compression_format:
            return None
        import yaml

        info = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        files = info.get("relative_file_paths") or []
        if info.get("storage_identifier") != "mcap" or len(files) != 1 or not str(files[0]).endswith(".mcap"):
            return None
        f = path / Path(str(files[0])).name
        return f if f.is_file() else None
    except Exception:  # noqa: BLE001 - rosbags already read it; this is only the fast path's check
        return None


# CMLF_MCAP_READER=rosbags reads every MCAP through rosbags (for comparison, or if you suspect
# the chunk reader): same messages, same order, about twice the CPU.
_CHUNK_READER = os.environ.get("CMLF_MCAP_READER", "chunks") != "rosbags"


class _RosbagsSource:
    """A rosbags Reader over a directory, a .mcap or a .db3. A bag in one indexed MCAP file is
    read chunk by chunk (bagio.mcap_chunks: the same messages in the same order, about half
    the CPU); rosbags reads everything else."""

    def __init__(self, path: Path):
        self.path = path
        self.reader = Reader(path)
        self.reader.open()
        self._chunks: tuple[Path, ChunkPlan] | None = None
        if _CHUNK_READER:
            f = _single_mcap_file(path, self.reader)
            plan = chunk_plan(f) if f is not None else None
            if plan is not None:
                self._chunks = (f, plan)
        self.topics: dict[str, TopicInfo] = {}
        for c in self.reader.connections:
            qos = QosProfile.parse(getattr(c.ext, "offered_qos_profiles", None))
            fmt = getattr(c.ext, "serialization_format", "cdr")
            info = self.topics.get(c.topic)
            if info is None:
                self.topics[c.topic] = TopicInfo(c.topic, c.msgtype, c.msgcount, qos, fmt)
            else:
                info.count += c.msgcount
                info.qos.extend(qos)
        self.start_ns = self.reader.start_time if self.reader.message_count else 0
        self.end_ns = self.reader.end_time if self.reader.message_count else 0

    def messages(self, topics: set[str], start, stop, skipped: list[Skipped]) -> Iterator[tuple[int, str, bytes]]:
        conns = [c for c in self.reader.connections if c.topic in topics]
        if not conns:
            return
        n, last = 0, None
        try:
            if self._chunks is not None:
                f, plan = self._chunks
                for t, topic, raw in iter_messages(f, plan, {c.topic for c in conns}, start, stop):
                    n += 1
                    last = t
                    yield t, topic, raw
                return
            for c, t, raw in self.reader.messages(conns, start=start, stop=stop):
                n += 1
                last = t
                yield t, c.topic, raw
        except GeneratorExit:
            raise
        except Exception as exc:  # noqa: BLE001 - damaged data ends this source, not the replay
            where = f"after {n} messages (last stamp {last} ns)" if n else "before the first message"
            skipped.append(Skipped(str(self.path), f"read error {where}: {type(exc).__name__}: {exc}"))

    def close(self) -> None:
        try:
            self.reader.close()
        except Exception:  # noqa: BLE001
            pass


class _McapScanSource:
    """Sequential scan of a (possibly truncated) MCAP file with the ``mcap`` library.

    The first pass collects channels, counts and the time range and stops at the
    first damaged record; the second pass yields messages up to that point,
    re-ordered by log time with a bounded buffer (MCAP writers append in time order).
    """

    REORDER_NS = 2_000_000_000

    def __init__(self, path: Path, qos_hint: dict[str, list[QosProfile]] | None = None):
        from mcap.records import Channel, Message, Schema
        from mcap.stream_reader import StreamReader

        self.path = path
        self._classes = (Channel, Message, Schema)
        self._stream_reader = StreamReader
        schemas: dict[int, str] = {}
        self.channels: dict[int, str] = {}
        self.topics: dict[str, TopicInfo] = {}
        self.start_ns, self.end_ns = 0, 0
        self.good_messages = 0
        self.error: str | None = None
        n = 0
        with path.open("rb") as f:
            try:
                for rec in StreamReader(f).records:
                    if isinstance(rec, Schema):
                        schemas[rec.id] = rec.name
                    elif isinstance(rec, Channel):
                        qos = QosProfile.parse(rec.metadata.get("offered_qos_profiles", ""))
                        if not qos and qos_hint:
                            qos = list(qos_hint.get(rec.topic, []))
                        msgtype = schemas.get(rec.schema_id, "")
                        self.channels[rec.id] = rec.topic
                        if rec.topic not in self.topics:
                            self.topics[rec.topic] = TopicInfo(rec.topic, msgtype, 0, qos, rec.message_encoding)
                    elif isinstance(rec, Message):
                        topic = self.channels.get(rec.channel_id)
                        if topic is None:
                            continue
                        self.topics[topic].count += 1
                        t = rec.log_time
                        self.start_ns = t if n == 0 else min(self.start_ns, t)
                        self.end_ns = max(self.end_ns, t)
                        n += 1
            except Exception as exc:  # noqa: BLE001 - the readable prefix is what we play
                self.error = f"{type(exc).__name__}: {exc}" or type(exc).__name__
        self.good_messages = n
        if n == 0 and not self.topics:
            raise BagCorruptError(
                f"{path}: damaged MCAP, no readable channel or message ({self.error or 'empty'})"
            )

    def messages(self, topics: set[str], start, stop, skipped: list[Skipped]) -> Iterator[tuple[int, str, bytes]]:
        Message = self._classes[1]
        wanted = {cid for cid, tp in self.channels.items() if tp in topics}
        heap: list[tuple[int, int, str, bytes]] = []
        seq = 0
        seen = 0
        with self.path.open("rb") as f:
            try:
                for rec in self._stream_reader(f).records:
                    if not isinstance(rec, Message):
                        continue
                    seen += 1
                    if seen > self.good_messages:
                        break
                    if rec.channel_id not in wanted:
                        continue
                    t = rec.log_time
                    if (start is not None and t < start) or (stop is not None and t >= stop):
                        continue
                    heapq.heappush(heap, (t, seq, self.channels[rec.channel_id], bytes(rec.data)))
                    seq += 1
                    while heap and heap[0][0] < t - self.REORDER_NS:
                        t0, _, tp, raw = heapq.heappop(heap)
                        yield t0, tp, raw
            except Exception:  # noqa: BLE001 - reported once from the first pass
                pass
        while heap:
            t0, _, tp, raw = heapq.heappop(heap)
            yield t0, tp, raw

    def close(self) -> None:
        pass


def _metadata_qos(folder: Path) -> dict[str, list[QosProfile]]:
    """Offered QoS per topic from a (possibly damaged) metadata.yaml; {} if unreadable."""
    meta = folder / "metadata.yaml"
    try:
        import yaml

        doc = yaml.safe_load(meta.read_text())
        out = {}
        for item in doc["rosbag2_bagfile_information"]["topics_with_message_count"]:
            tm = item["topic_metadata"]
            out[tm["name"]] = QosProfile.parse(tm.get("offered_qos_profiles", ""))
        return out
    except Exception:  # noqa: BLE001
        return {}


# --------------------------------------------------------------------------- reader
_MCAP_MAGIC = b"\x89MCAP0\r\n"


class BagReader:
    """Read a rosbag2 directory, a .mcap or a .db3 file (see the module docstring).

    >>> with BagReader("bags/episode_000") as bag:            # doctest: +SKIP
    ...     for topic, stamp_ns, raw in bag.messages(topics=["/tactile/*"]):
    ...         ...
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.skipped: list[Skipped] = []
        self._sources: list[Any] = []
        if not self.path.exists():
            raise BagNotFoundError(f"bag not found: {self.path} does not exist")
        try:
            self._open()
        except BaseException:
            self.close()
            raise
        self.topics: dict[str, TopicInfo] = {}
        for src in self._sources:
            for name, info in src.topics.items():
                have = self.topics.get(name)
                if have is None:
                    self.topics[name] = TopicInfo(name, info.msgtype, info.count, list(info.qos), info.serialization_format)
                else:
                    have.count += info.count
                    have.qos.extend(q for q in info.qos if q not in have.qos)
        for name, info in self.topics.items():
            if info.serialization_format not in ("cdr", ""):
                self.skipped.append(Skipped(name, f"serialization format {info.serialization_format!r} is not CDR"))
        stamps = [(s.start_ns, s.end_ns) for s in self._sources if any(t.count for t in s.topics.values())]
        self.start_ns = min((a for a, _ in stamps), default=0)
        self.end_ns = max((b for _, b in stamps), default=0)

    # -- opening
    def _open(self) -> None:
        p = self.path
        if p.is_dir():
            if (p / "metadata.yaml").is_file():
                try:
                    self._sources.append(_RosbagsSource(p))
                    return
                except Exception as exc:  # noqa: BLE001 - fall back to the storage files
                    reason = f"{type(exc).__name__}: {exc}"
            else:
                reason = "no metadata.yaml"
            files = sorted(list(p.glob("*.mcap")) + list(p.glob("*.db3")))
            if not files:
                if (p / "metadata.yaml").is_file():
                    raise BagCorruptError(f"{p}: cannot read the bag ({reason}) and it holds no .mcap/.db3 file")
                raise BagFormatError(f"{p}: not a rosbag2 directory (no metadata.yaml, no .mcap or .db3 file)")
            self.skipped.append(Skipped(str(p / "metadata.yaml"), f"unusable ({reason}); reading the storage files directly"))
            hint = _metadata_qos(p)
            errors = []
            for f in files:
                try:
                    self._sources.append(self._open_file(f, hint))
                except BagError as exc:
                    errors.append(str(exc))
                    self.skipped.append(Skipped(str(f), str(exc)))
            if not self._sources:
                raise BagCorruptError(f"{p}: no readable storage file: " + "; ".join(errors))
            return
        if p.suffix not in (".mcap", ".db3"):
            raise BagFormatError(f"{p}: unrecognised bag format {p.suffix!r} (expected a rosbag2 directory, .mcap or .db3)")
        self._sources.append(self._open_file(p, None))

    def _open_file(self, f: Path, hint: dict | None):
        if f.stat().st_size == 0:
            raise BagCorruptError(f"{f}: empty file (0 bytes)")
        if f.suffix == ".mcap":
            with f.open("rb") as fh:
                if fh.read(len(_MCAP_MAGIC)) != _MCAP_MAGIC:
                    raise BagFormatError(f"{f}: not an MCAP file (it does not start with the MCAP magic bytes)")
        try:
            src = _RosbagsSource(f)
        except Exception as exc:  # noqa: BLE001
            reason = f"{type(exc).__name__}: {exc}"
            if f.suffix == ".mcap":
                scan = _McapScanSource(f, hint)  # raises BagCorruptError if nothing is readable
                what = f"damaged MCAP ({reason}); read {scan.good_messages} messages sequentially"
                if scan.error:
                    what += f", stopped at: {scan.error}"
                self.skipped.append(Skipped(str(f), what))
                return scan
            if "noncdr" in reason.lower() or "serialization" in reason.lower():
                raise BagFormatError(f"{f}: {reason}") from exc
            raise BagCorruptError(f"{f}: cannot read ({reason})") from exc
        if hint:
            for name, info in src.topics.items():
                if not info.qos and name in hint:
                    info.qos = list(hint[name])
        return src

    # -- queries
    @property
    def duration_ns(self) -> int:
        return max(0, self.end_ns - self.start_ns)

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self.topics.values())

    def messages(
        self,
        topics: Sequence[str] | None = None,
        exclude: Sequence[str] | None = None,
        start_ns: int | None = None,
        stop_ns: int | None = None,
    ) -> Iterator[tuple[str, int, bytes]]:
        """Yield ``(topic, stamp_ns, raw)`` in time order for the selected topics
        (exact names or globs) with ``start_ns <= stamp < stop_ns``."""
        keep = set(select_topics(self.topics, topics, exclude))
        gens = [s.messages(keep, start_ns, stop_ns, self.skipped) for s in self._sources]
        if len(gens) == 1:
            for t, tp, raw in gens[0]:
                yield tp, t, raw
        else:
            for t, tp, raw in heapq.merge(*gens, key=lambda m: m[0]):
                yield tp, t, raw

    def close(self) -> None:
        for s in self._sources:
            s.close()
        self._sources = []

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# --------------------------------------------------------------------------- reader process
def _serve_messages(out, path: str, topics, exclude, start_ns, stop_ns,
                    max_batch: int = 256, max_bytes: int = 8 << 20) -> None:
    """Body of the :class:`ProcessPrefetch` child: read the bag, write frames to `out`.

    A frame is ``kind (1 byte) + u32 length + body``. Kind ``B`` (data): ``u32 n +
    u16[n] topic index + i64[n] stamp + u32[n] size + payloads``; kind ``C`` (control,
    JSON): ``["topics", names]`` first, ``["end", [skipped...]]`` last, ``["error", text]``."""
    import json
    import struct
    from array import array

    def frame(kind: bytes, body: bytes) -> None:
        out.write(kind + struct.pack("<I", len(body)))
        out.write(body)

    def control(obj) -> None:
        frame(b"C", json.dumps(obj).encode())
        out.flush()

    try:
        with BagReader(path) as bag:
            names = sorted(bag.topics)
            index = {n: i for i, n in enumerate(names)}
            control(["topics", names])
            ti, ts, ln, parts = array("H"), array("q"), array("I"), []
            nbytes, limit = 0, 16  # a small first batch: playback starts sooner

            def flush() -> None:
                frame(b"B", b"".join([struct.pack("<I", len(ti)), ti.tobytes(), ts.tobytes(), ln.tobytes(), *parts]))
                out.flush()
                del ti[:], ts[:], ln[:], parts[:]

            for topic, t, raw in bag.messages(topics, exclude, start_ns, stop_ns):
                ti.append(index[topic])
                ts.append(t)
                ln.append(len(raw))
                parts.append(raw)
                nbytes += len(raw)
                if len(ti) >= limit or nbytes >= max_bytes:
                    flush()
                    nbytes, limit = 0, max_batch
            if len(ti):
                flush()
            control(["end", [str(x) for x in bag.skipped]])
    except BagError as exc:
        control(["error", str(exc)])
    except (BrokenPipeError, OSError):
        pass  # the parent went away
    except BaseException as exc:  # noqa: BLE001 - reported to the parent
        try:
            control(["error", f"{type(exc).__name__}: {exc}"])
        except Exception:  # noqa: BLE001
            pass


def _serve_main() -> None:
    """Entry of the reader child process (``python -c``): arguments as JSON in argv[1]."""
    import json
    import signal as _signal
    import sys as _sys

    _signal.signal(_signal.SIGINT, _signal.SIG_IGN)  # the parent decides when to stop
    a = json.loads(_sys.argv[1])
    _serve_messages(_sys.stdout.buffer, a["path"], a["topics"], a["exclude"], a["start_ns"], a["stop_ns"])


class BatchQueue:
    """A bounded queue of message batches filled by a producer thread (``_run``, which
    subclasses implement with ``_put``) and iterated by the playing thread.

    ``prime()`` waits for the first batch; iteration yields ``(topic, stamp_ns, raw)``
    until the producer puts ``None``, stops, or ``should_stop()`` turns true."""

    def __init__(self, should_stop=None, depth: int = 4):
        import queue
        import threading

        self._stop = should_stop or (lambda: False)
        self._closed = False
        self.error: BaseException | None = None
        self._first: list = []
        self._q: queue.Queue = queue.Queue(maxsize=depth)
        self._thread = threading.Thread(target=self._run, name=type(self).__name__, daemon=True)

    def _run(self) -> None:  # pragma: no cover - subclasses
        raise NotImplementedError

    def _put(self, item) -> bool:
        import queue

        while not (self._closed or self._stop()):
            try:
                self._q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def _next_batch(self):
        import queue

        while True:
            try:
                return self._q.get(timeout=0.1)
            except queue.Empty:
                if self._stop() or self._closed:
                    return None
                if not self._thread.is_alive() and self._q.empty():
                    return None

    def prime(self) -> None:
        """Wait for the first batch (so the first messages are not late)."""
        b = self._next_batch()
        self._first = b if b is not None else []
        if b is None:
            self._closed = True

    def __iter__(self):
        if self._first:
            yield from self._first
            self._first = []
        while not self._closed:
            b = self._next_batch()
            if b is None:
                return
            yield from b

    def _drain(self) -> None:
        """Mark closed, empty the queue (unblocks the producer) and join its thread."""
        import queue

        self._closed = True
        try:
            while True:
                self._q.get_nowait()
        except queue.Empty:
            pass
        self._thread.join(timeout=2.0)


class ProcessPrefetch(BatchQueue):
    """Iterate ``(topic, stamp_ns, raw)`` of a bag read by a separate process.

    Decompressing an MCAP chunk is one long C call that holds the GIL (tens of ms for the
    8 MB chunks of the episode bags); in a thread of the playing process it would delay
    every message due meanwhile. A reader process does not share the GIL: the playing
    process only receives ready batches over a pipe (reads release the GIL); a thread
    here splits them into a bounded queue (``depth`` batches; the pipe blocks the reader
    when it is full, so memory stays bounded).

    ``prime()`` waits for the first batch; after the iteration ``error`` holds a fatal
    read error (a BagError) and ``skipped`` the reader's skip descriptions (strings)."""

    def __init__(self, path, topics=None, exclude=None, start_ns=None, stop_ns=None, should_stop=None,
                 depth: int = 4):
        import json
        import os
        import subprocess
        import sys

        super().__init__(should_stop, depth)
        self.skipped: list[str] = []
        pkg_root = str(Path(__file__).resolve().parents[2])  # the directory holding cmlf_ros/
        env = dict(os.environ)
        env["PYTHONPATH"] = pkg_root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        spec = json.dumps({"path": str(path), "topics": list(topics) if topics else None,
                           "exclude": list(exclude) if exclude else None, "start_ns": start_ns, "stop_ns": stop_ns})
        self._proc = subprocess.Popen(
            [sys.executable, "-c", "from cmlf_ros.bagio.reader import _serve_main; _serve_main()", spec],
            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, env=env, bufsize=1 << 20)
        self._thread.start()

    def _read(self, n: int) -> bytes:
        buf = self._proc.stdout.read(n)
        if buf is None or len(buf) < n:
            raise EOFError(f"reader process output ended (exit code {self._proc.poll()})")
        return buf

    def _run(self) -> None:
        import json
        import struct
        from array import array

        names: list[str] = []
        try:
            while not (self._closed or self._stop()):
                head = self._read(5)
                kind, size = head[:1], struct.unpack("<I", head[1:])[0]
                data = self._read(size)
                if kind == b"C":
                    what, value = json.loads(data)
                    if what == "topics":
                        names = value
                    elif what == "end":
                        self.skipped = list(value)
                        return
                    elif what == "error":
                        self.error = BagError(f"bag reader: {value}")
                        return
                    continue
                (n,) = struct.unpack_from("<I", data, 0)
                o = 4
                ti, ts, ln = array("H"), array("q"), array("I")
                ti.frombytes(data[o:o + 2 * n])
                o += 2 * n
                ts.frombytes(data[o:o + 8 * n])
                o += 8 * n
                ln.frombytes(data[o:o + 4 * n])
                o += 4 * n
                batch = []
                for i in range(n):
                    size = ln[i]
                    batch.append((names[ti[i]], ts[i], data[o:o + size]))
                    o += size
                if not self._put(batch):
                    return
        except (EOFError, OSError, ValueError) as exc:
            if not self._closed:
                self.error = BagError(f"bag reader process: {exc}")
        finally:
            self._put(None)

    def close(self) -> None:
        self._closed = True
        if self._proc.poll() is None:
            self._proc.terminate()
        self._drain()
        try:
            self._proc.wait(timeout=2.0)
        except Exception:  # noqa: BLE001
            self._proc.kill()
        try:
            self._proc.stdout.close()
        except Exception:  # noqa: BLE001
            pass
