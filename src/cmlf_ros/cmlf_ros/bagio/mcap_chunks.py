"""Message iteration over an indexed, chunked MCAP file, one chunk at a time (ROS-free).

rosbags' MCAP reader walks the records of every chunk through ``BytesIO`` reads: about half
of a raw read of a bundled bag is that Python (the other half is zstd). This module reads
each chunk record once, decompresses it and walks its records with ``struct.unpack_from``
on the decompressed buffer. It yields what rosbags yields, in the same order.

It takes only the common layout: a summary section with a chunk index (what rosbags and
rosbag2 write), chunks that do not overlap in log time, compression "", "zstd" or "lz4".
For anything else :func:`chunk_plan` returns None and the caller reads with rosbags.
Within a chunk messages are ordered by log time, ties in file order (a stable sort, as
rosbags); chunks that do not overlap can then be concatenated.

MCAP layout (https://mcap.dev/spec): a record is opcode (1 byte), length (uint64 LE) and
the body. Chunk (0x06) body: message_start_time, message_end_time, uncompressed_size
(uint64 each), uncompressed_crc (uint32), compression (uint32 length + UTF-8), records
(uint64 length + bytes). Message (0x05) body: channel_id (uint16), sequence (uint32),
log_time, publish_time (uint64 each), data (the rest).
"""
from __future__ import annotations

import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from operator import itemgetter
from pathlib import Path

_RECORD = struct.Struct("<BQ")                 # opcode, body length
_CHUNK_HEAD = struct.Struct("<QQQI")           # start, end, uncompressed size, crc
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_MESSAGE_HEAD = struct.Struct("<HIQQ")         # channel, sequence, log time, publish time
_OP_MESSAGE = 0x05
_OP_CHUNK = 0x06


class ChunkError(ValueError):
    """A chunk record that does not read back (wrong opcode, size, checksum, compression)."""


@dataclass(frozen=True)
class ChunkRef:
    offset: int            # file offset of the chunk record (its opcode byte)
    length: int            # bytes of the whole record
    start_ns: int          # message_start_time
    end_ns: int            # message_end_time
    channels: frozenset[int] | None   # channel ids with messages in it (message index); None = unknown


@dataclass(frozen=True)
class ChunkPlan:
    chunks: list[ChunkRef]           # in file order, non-overlapping in time
    topics: dict[int, str]           # channel id -> topic


def chunk_plan(path: str | Path) -> ChunkPlan | None:
    """The chunks of `path` to read in order, or None when this reader does not apply (no
    summary or chunk index, overlapping chunks, unknown compression, unreadable summary)."""
    try:
        from mcap.reader import make_reader

        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
    except Exception:  # noqa: BLE001 - rosbags will say what is wrong with the file
        return None
    if summary is None or not summary.chunk_indexes:
        return None
    idx = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    if any(c.compression not in ("", "zstd", "lz4") for c in idx):
        return None
    if any(b.message_start_time < a.message_end_time for a, b in zip(idx, idx[1:])):
        return None
    chunks = [ChunkRef(int(c.chunk_start_offset), int(c.chunk_length), int(c.message_start_time),
                       int(c.message_end_time),
                       frozenset(int(k) for k in c.message_index_offsets) if c.message_index_offsets else None)
              for c in idx]
    return ChunkPlan(chunks, {int(k): ch.topic for k, ch in summary.channels.items()})


def _decompress(data: memoryview, compression: str) -> bytes:
    """bytes, never a memoryview: message payloads are sliced from it and handed to
    Publisher.publish, which takes bytes only."""
    if compression == "":
        return bytes(data)
    if compression == "zstd":
        from backports import zstd

        return zstd.decompress(data)
    import lz4.frame

    return lz4.frame.decompress(data)


def read_chunk(f, ref: ChunkRef) -> bytes:
    """The decompressed records of one chunk, checked against its size and checksum."""
    f.seek(ref.offset)
    rec = f.read(ref.length)
    if len(rec) != ref.length:
        raise ChunkError(f"chunk at byte {ref.offset}: file ends after {len(rec)} of {ref.length} bytes")
    op, _ = _RECORD.unpack_from(rec, 0)
    if op != _OP_CHUNK:
        raise ChunkError(f"chunk at byte {ref.offset}: opcode {op:#04x}, expected {_OP_CHUNK:#04x}")
    _, _, size, crc = _CHUNK_HEAD.unpack_from(rec, 9)
    pos = 9 + _CHUNK_HEAD.size
    (clen,) = _U32.unpack_from(rec, pos)
    compression = rec[pos + 4:pos + 4 + clen].decode()
    pos += 4 + clen
    (rlen,) = _U64.unpack_from(rec, pos)
    pos += 8
    try:
        raw = _decompress(memoryview(rec)[pos:pos + rlen], compression)
    except Exception as exc:  # noqa: BLE001 - zstd/lz4 raise their own types
        raise ChunkError(f"chunk at byte {ref.offset}: {compression} data does not decompress ({exc})") from exc
    if len(raw) != size:
        raise ChunkError(f"chunk at byte {ref.offset}: {len(raw)} bytes decompressed, its header says {size}")
    if crc and zlib.crc32(raw) != crc:
        raise ChunkError(f"chunk at byte {ref.offset}: checksum mismatch")
    return raw


def chunk_messages(raw: bytes, wanted: dict[int, str], start_ns: int, stop_ns: int) -> list[tuple[int, str, bytes]]:
    """(log_time, topic, data) of the chunk's messages on `wanted` channels with
    start_ns <= log_time < stop_ns, by log time (ties in file order)."""
    out = []
    append = out.append
    record, head = _RECORD.unpack_from, _MESSAGE_HEAD.unpack_from
    pos, n = 0, len(raw)
    while pos < n:
        op, length = record(raw, pos)
        body = pos + 9
        if op == _OP_MESSAGE:
            ch, _, t, _ = head(raw, body)
            if start_ns <= t < stop_ns:
                topic = wanted.get(ch)
                if topic is not None:
                    append((t, topic, raw[body + 22:body + length]))
        pos = body + length
    if pos != n:
        raise ChunkError(f"chunk records overrun the chunk by {pos - n} bytes")
    out.sort(key=itemgetter(0))
    return out


def iter_messages(path: str | Path, plan: ChunkPlan, topics: set[str], start_ns: int | None = None,
                  stop_ns: int | None = None) -> Iterator[tuple[int, str, bytes]]:
    """(log_time, topic, data) of `topics` in log-time order. Raises ChunkError (or OSError)
    where a chunk cannot be read; what came before it has been yielded."""
    wanted = {cid: t for cid, t in plan.topics.items() if t in topics}
    lo = -(2**63) if start_ns is None else int(start_ns)
    hi = 2**63 if stop_ns is None else int(stop_ns)
    with open(path, "rb") as f:
        for ref in plan.chunks:
            if ref.end_ns < lo or ref.start_ns >= hi or (ref.channels is not None and not ref.channels & wanted.keys()):
                continue
            # Both names are rebound only once the next chunk is in memory: freeing a chunk's
            # buffer before its messages made glibc hand the heap top back and fault it in
            # again for every chunk (206 k page faults per bundled bag instead of 22 k, 0.5 s
            # of system time).
            raw = read_chunk(f, ref)
            msgs = chunk_messages(raw, wanted, lo, hi)
            yield from msgs
