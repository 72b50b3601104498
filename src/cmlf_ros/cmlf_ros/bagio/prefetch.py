"""Reading a bag ahead of playback: in a separate process, in a thread, or inline (ROS-free).

All three are iterables of ``(topic, stamp_ns, raw)`` with the same protocol: ``prime()``
reads the first messages (before bag time starts running), iteration yields the rest,
``close()`` stops the reading, and afterwards ``error`` holds a fatal read error and
``skipped`` what was not read.

* :class:`ProcessPrefetch` - a reader process (``python -c`` running :func:`serve_messages`)
  sends :mod:`.wire` frames over a pipe. Decompressing an MCAP chunk is one long C call that
  holds the GIL (tens of ms for the 8 MB chunks of the episode bags); in a thread of the
  playing process it would delay every message due meanwhile.
* :class:`ThreadPrefetch` - a thread of this process reads into a bounded queue: the fastest
  at max rate, where nothing waits for a due time.
* :class:`InlineSource` - reads in the playing thread.
"""
from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import BinaryIO

from . import wire
from .errors import BagError
from .reader import BagReader

__all__ = ["BatchQueue", "InlineSource", "ProcessPrefetch", "ThreadPrefetch", "serve_messages"]


def serve_messages(out: BinaryIO, path: str, topics, exclude, start_ns, stop_ns,
                   max_batch: int = 256, max_bytes: int = 8 << 20) -> None:
    """Body of the :class:`ProcessPrefetch` child: read the bag, write :mod:`.wire` frames to
    `out` (the topic names, batches of at most `max_batch` messages or `max_bytes`, the first
    one small so that playback starts sooner, then the skipped parts or the error)."""
    def control(what: str, value) -> None:
        wire.write_frame(out, wire.CONTROL, wire.encode_control(what, value))
        out.flush()

    try:
        with BagReader(path) as bag:
            names = sorted(bag.topics)
            index = {n: i for i, n in enumerate(names)}
            control("topics", names)
            batch: list[tuple[int, int, bytes]] = []
            nbytes, limit = 0, 16
            for topic, t, raw in bag.messages(topics, exclude, start_ns, stop_ns):
                batch.append((index[topic], t, raw))
                nbytes += len(raw)
                if len(batch) >= limit or nbytes >= max_bytes:
                    wire.write_frame(out, wire.BATCH, wire.encode_batch(batch))
                    out.flush()
                    batch, nbytes, limit = [], 0, max_batch
            if batch:
                wire.write_frame(out, wire.BATCH, wire.encode_batch(batch))
            control("end", [str(x) for x in bag.skipped])
    except BagError as exc:
        control("error", str(exc))
    except (BrokenPipeError, OSError):
        pass  # the parent went away
    except BaseException as exc:  # noqa: BLE001 - reported to the parent
        try:
            control("error", f"{type(exc).__name__}: {exc}")
        except Exception:  # noqa: BLE001
            pass


def _serve_main() -> None:
    """Entry of the reader child process (``python -c``): arguments as JSON in argv[1]."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides when to stop
    a = json.loads(sys.argv[1])
    serve_messages(sys.stdout.buffer, a["path"], a["topics"], a["exclude"], a["start_ns"], a["stop_ns"])


class BatchQueue:
    """A bounded queue of message batches filled by a producer thread (``_run``, which
    subclasses implement with ``_put``) and iterated by the playing thread.

    ``prime()`` waits for the first batch; iteration yields ``(topic, stamp_ns, raw)``
    until the producer puts ``None``, stops, or ``should_stop()`` turns true."""

    def __init__(self, should_stop=None, depth: int = 4):
        self._stop = should_stop or (lambda: False)
        self._closed = False
        self.error: BaseException | None = None
        self._first: list = []
        self._q: queue.Queue = queue.Queue(maxsize=depth)
        self._thread = threading.Thread(target=self._run, name=type(self).__name__, daemon=True)

    def _run(self) -> None:  # pragma: no cover - subclasses
        raise NotImplementedError

    def _put(self, item) -> bool:
        while not (self._closed or self._stop()):
            try:
                self._q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def _next_batch(self):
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
        super().__init__(should_stop, depth)
        self.skipped: list[str] = []
        pkg_root = str(Path(__file__).resolve().parents[2])  # the directory holding cmlf_ros/
        env = dict(os.environ)
        env["PYTHONPATH"] = pkg_root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        spec = json.dumps({"path": str(path), "topics": list(topics) if topics else None,
                           "exclude": list(exclude) if exclude else None, "start_ns": start_ns, "stop_ns": stop_ns})
        self._proc = subprocess.Popen(
            [sys.executable, "-c", "from cmlf_ros.bagio.prefetch import _serve_main; _serve_main()", spec],
            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, env=env, bufsize=1 << 20)
        self._thread.start()

    def _read(self, n: int) -> bytes:
        buf = self._proc.stdout.read(n)
        if buf is None or len(buf) < n:
            raise EOFError(f"reader process output ended (exit code {self._proc.poll()})")
        return buf

    def _run(self) -> None:
        names: list[str] = []
        try:
            while not (self._closed or self._stop()):
                kind, data = wire.read_frame(self._read)
                if kind == wire.CONTROL:
                    what, value = wire.decode_control(data)
                    if what == "topics":
                        names = value
                    elif what == "end":
                        self.skipped = list(value)
                        return
                    elif what == "error":
                        self.error = BagError(f"bag reader: {value}")
                        return
                    continue
                if not self._put(wire.decode_batch(data, names)):
                    return
        except (EOFError, OSError, ValueError, IndexError) as exc:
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


class ThreadPrefetch(BatchQueue):
    """Reads `messages` in a background thread, in batches, into a bounded queue, so that
    reading (chunk decompression, a few ms at chunk boundaries) overlaps the waits of paced
    playback instead of delaying the messages behind it. Batches are cut at ``max_batch``
    messages or ``max_bytes``; at most ``depth`` batches are buffered."""

    def __init__(self, messages: Iterable[tuple[str, int, bytes]], should_stop: Callable[[], bool] | None = None,
                 max_batch: int = 256, max_bytes: int = 8 << 20, depth: int = 4):
        super().__init__(should_stop, depth)
        self.skipped: list[str] = []
        self._gen = messages
        self._max_batch, self._max_bytes = max_batch, max_bytes
        self._thread.start()

    def _run(self) -> None:
        batch, nbytes, limit = [], 0, 16  # a small first batch: playback starts sooner
        try:
            for item in self._gen:
                batch.append(item)
                nbytes += len(item[2])
                if len(batch) >= limit or nbytes >= self._max_bytes:
                    if not self._put(batch):
                        return
                    batch, nbytes, limit = [], 0, self._max_batch
            if batch:
                self._put(batch)
        except BaseException as exc:  # noqa: BLE001 - handed to the playback thread
            self.error = exc
        finally:
            self._put(None)

    def close(self) -> None:
        self._drain()


class InlineSource:
    """Reads in the playing thread (the first message still before the clock starts)."""

    def __init__(self, messages: Iterable[tuple[str, int, bytes]]):
        self._it = iter(messages)
        self._first = None
        self.error: BaseException | None = None
        self.skipped: list[str] = []

    def prime(self) -> None:
        self._first = next(self._it, None)

    def __iter__(self) -> Iterator[tuple[str, int, bytes]]:
        if self._first is not None:
            yield self._first
        yield from self._it

    def close(self) -> None:
        pass


def open_source(bag: BagReader, reader: str, topics: list[str], start_ns: int | None, stop_ns: int | None,
                should_stop: Callable[[], bool], max_rate: bool, warn: Callable[[str], None]):
    """The source for one pass over `bag`: `reader` is "process", "thread", "inline" or "auto"
    (a reader process when paced, so no GIL-holding decompression delays a due message; a
    thread at max rate, where nothing is due). A reader process that cannot start falls back
    to a thread (`warn` says so)."""
    if reader == "auto":
        reader = "thread" if max_rate else "process"
    if reader == "process":
        try:
            return ProcessPrefetch(bag.path, topics, None, start_ns, stop_ns, should_stop)
        except OSError as exc:
            warn(f"cannot start the bag reader process ({exc}); reading in a thread")
            reader = "thread"
    messages = bag.messages(topics, None, start_ns, stop_ns)
    return ThreadPrefetch(messages, should_stop) if reader == "thread" else InlineSource(messages)
