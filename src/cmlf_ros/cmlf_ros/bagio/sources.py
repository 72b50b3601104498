"""What a bag holds, and the two ways of reading a storage file (ROS-free).

:class:`TopicInfo` and :class:`Skipped` describe a bag's topics and what could not be read;
:func:`select_topics` applies include / exclude lists. A *source* yields ``(log_time, topic,
raw)`` in time order and appends what it could not read to a list of :class:`Skipped`:

* :class:`RosbagsSource` - rosbags' Reader over a directory, a .mcap or a .db3; a bag in one
  indexed MCAP file is read chunk by chunk by :mod:`.mcap_chunks` instead (the same messages
  in the same order, about half the CPU) unless ``CMLF_MCAP_READER=rosbags``;
* :class:`McapScanSource` - a sequential record scan of a damaged MCAP (no footer or summary,
  cut inside a chunk): its readable prefix.
"""
from __future__ import annotations

import fnmatch
import heapq
import os
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from rosbags.rosbag2 import Reader

from .errors import BagCorruptError
from .mcap_chunks import ChunkPlan, chunk_plan, iter_messages
from .qos import QosProfile

__all__ = ["McapScanSource", "RosbagsSource", "Skipped", "TopicInfo", "metadata_qos", "select_topics"]


@dataclass
class TopicInfo:
    name: str
    msgtype: str  # e.g. "sensor_msgs/msg/Image"
    count: int = 0
    qos: list[QosProfile] = field(default_factory=list)
    serialization_format: str = "cdr"
    msgdef: str = ""  # the message definition the bag stores (ros2msg text), "" when none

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


class RosbagsSource:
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
                msgdef = getattr(c.msgdef, "data", "") or ""
                self.topics[c.topic] = TopicInfo(c.topic, c.msgtype, c.msgcount, qos, fmt, msgdef)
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


class McapScanSource:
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
        schema_text: dict[int, str] = {}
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
                        schema_text[rec.id] = bytes(rec.data).decode("utf-8", errors="replace")
                    elif isinstance(rec, Channel):
                        qos = QosProfile.parse(rec.metadata.get("offered_qos_profiles", ""))
                        if not qos and qos_hint:
                            qos = list(qos_hint.get(rec.topic, []))
                        msgtype = schemas.get(rec.schema_id, "")
                        self.channels[rec.id] = rec.topic
                        if rec.topic not in self.topics:
                            self.topics[rec.topic] = TopicInfo(rec.topic, msgtype, 0, qos, rec.message_encoding,
                                                               schema_text.get(rec.schema_id, ""))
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


def metadata_qos(folder: Path) -> dict[str, list[QosProfile]]:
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
