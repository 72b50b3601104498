"""Open a recorded bag and iterate its raw messages in time order (ROS-free).

Accepted inputs: a rosbag2 directory (``metadata.yaml`` + storage files), a single
``.mcap`` file or a single ``.db3`` file. Messages are yielded as
``(topic, stamp_ns, raw_cdr_bytes)``; the bytes go to ``Publisher.publish`` unchanged.
The storage files are read by the sources of :mod:`.sources` (chunk by chunk for one indexed
MCAP file, rosbags for everything else); errors are those of :mod:`.errors`:

* :class:`BagNotFoundError` - the path does not exist (also a ``FileNotFoundError``);
* :class:`BagFormatError`   - not a bag we can read (unknown suffix, empty folder, not an
  MCAP file, non-CDR serialization);
* :class:`BagCorruptError`  - the file is damaged and nothing at all could be read (an empty
  file, for one).

A damaged file that is partly readable is *played as far as it goes*: a truncated
MCAP (no footer / summary, cut inside a chunk) falls back to a sequential record
scan with the ``mcap`` library, a rosbag2 directory whose ``metadata.yaml`` is missing
or broken falls back to its storage files, and an error in the middle of
iteration ends that source. Every such event is appended to
:attr:`BagReader.skipped`, so a caller can list what was not played. Nothing here
blocks on anything but file reads, so it never hangs.

The QoS model (:mod:`.qos`), the topic descriptions (:mod:`.sources`) and the errors are
re-exported here, the names a bag tool needs in one import.
"""
from __future__ import annotations

import heapq
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from .errors import BagCorruptError, BagError, BagFormatError, BagNotFoundError
from .qos import QosProfile, apply_qos_override, load_qos_overrides, replay_qos
from .sources import McapScanSource, RosbagsSource, Skipped, TopicInfo, metadata_qos, select_topics

__all__ = [
    "BagCorruptError",
    "BagError",
    "BagFormatError",
    "BagNotFoundError",
    "BagReader",
    "QosProfile",
    "Skipped",
    "TopicInfo",
    "apply_qos_override",
    "load_qos_overrides",
    "replay_qos",
    "select_topics",
]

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
                    self.topics[name] = TopicInfo(name, info.msgtype, info.count, list(info.qos),
                                                  info.serialization_format, info.msgdef)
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
                    self._sources.append(RosbagsSource(p))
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
            self.skipped.append(Skipped(str(p / "metadata.yaml"),
                                        f"unusable ({reason}); reading the storage files directly"))
            hint = metadata_qos(p)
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
            raise BagFormatError(f"{p}: unrecognised bag format {p.suffix!r} "
                                 "(expected a rosbag2 directory, .mcap or .db3)")
        self._sources.append(self._open_file(p, None))

    def _open_file(self, f: Path, hint: dict | None):
        if f.stat().st_size == 0:
            raise BagCorruptError(f"{f}: empty file (0 bytes)")
        if f.suffix == ".mcap":
            with f.open("rb") as fh:
                if fh.read(len(_MCAP_MAGIC)) != _MCAP_MAGIC:
                    raise BagFormatError(f"{f}: not an MCAP file (it does not start with the MCAP magic bytes)")
        try:
            src = RosbagsSource(f)
        except Exception as exc:  # whatever rosbags raises for a damaged file: the scan says more
            reason = f"{type(exc).__name__}: {exc}"
            if f.suffix == ".mcap":
                scan = McapScanSource(f, hint)  # raises BagCorruptError if nothing is readable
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
