"""Running the pipeline's processes: start them, release the replay once the nodes are up,
prefix their output, supervise them, and stop them (SIGINT -> SIGTERM -> SIGKILL)."""
from __future__ import annotations

import os
import shlex
import signal
import subprocess
import sys
import threading
import time

from .config import ProcSpec, Settings
from .flush import BagStepCount, FlushPolicy
from .graph import GraphWatcher
from .output import print_lock, say

__all__ = ["EXIT_CONFIG", "EXIT_FAILED", "EXIT_OK", "Child", "describe_rc", "run", "stop_all"]

EXIT_OK, EXIT_FAILED, EXIT_CONFIG = 0, 1, 2


def _die_with_parent() -> None:
    """In the child before exec: get SIGTERM when the pipeline dies (even by SIGKILL), so no
    node outlives it (Linux prctl PR_SET_PDEATHSIG; a no-op elsewhere)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM, 0, 0, 0)
    except Exception:  # noqa: BLE001
        pass


class Child:
    """A started process whose output lines are prefixed with its name."""

    def __init__(self, spec: ProcSpec, width: int, stdin_pipe: bool = False):
        self.spec = spec
        self.reported = False   # a non-required child's end was reported
        self.label = f"[{spec.name}]".ljust(width + 2)
        env = dict(os.environ, PYTHONUNBUFFERED="1", RCUTILS_LOGGING_BUFFERED_STREAM="0")
        env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
        self.proc = subprocess.Popen(spec.command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     stdin=subprocess.PIPE if stdin_pipe else subprocess.DEVNULL,
                                     start_new_session=True, env=env,
                                     preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None)
        self.thread = threading.Thread(target=self._pump, daemon=True)
        self.thread.start()

    def _pump(self) -> None:
        for raw in iter(self.proc.stdout.readline, b""):
            line = raw.decode("utf-8", "replace").rstrip("\n")
            for part in line.split("\r"):
                if part.strip():
                    with print_lock:
                        sys.stdout.write(f"{self.label} {part}\n")
                        sys.stdout.flush()
        self.proc.stdout.close()

    def poll(self):
        return self.proc.poll()

    def release(self) -> None:
        """The start line of a child started with ``--start-on-stdin`` (then EOF)."""
        if self.proc.stdin is not None:
            try:
                self.proc.stdin.write(b"go\n")
                self.proc.stdin.close()
            except (BrokenPipeError, OSError):
                pass   # it is gone: the main loop reports that

    def signal(self, sig: int) -> None:
        if self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, sig)
            except (ProcessLookupError, PermissionError):
                pass


def describe_rc(rc: int) -> str:
    if rc < 0:
        try:
            return f"killed by {signal.Signals(-rc).name}"
        except ValueError:
            return f"killed by signal {-rc}"
    return f"exit code {rc}"


def _insert_before_ros_args(cmd: list[str], extra: list[str]) -> list[str]:
    """`cmd` with `extra` before its ``--ros-args`` (or at the end)."""
    i = cmd.index("--ros-args") if "--ros-args" in cmd else len(cmd)
    return cmd[:i] + extra + cmd[i:]


def stop_all(children: list[Child], timeout: float) -> None:
    """SIGINT -> SIGTERM -> SIGKILL, by stop_order group (the recorder last)."""
    for order in sorted({c.spec.stop_order for c in children}):
        group = [c for c in children if c.spec.stop_order == order and c.poll() is None]
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            if not group:
                break
            if sig != signal.SIGINT:
                say(f"escalating to {sig.name}: {', '.join(c.spec.name for c in group)}")
            for c in group:
                c.signal(sig)
            end = time.monotonic() + timeout
            while time.monotonic() < end and any(c.poll() is None for c in group):
                time.sleep(0.05)
            group = [c for c in group if c.poll() is None]
    for c in children:
        try:
            c.proc.wait(timeout=2)
        except subprocess.TimeoutExpired:
            pass
        c.thread.join(timeout=2)


def run(procs: list[ProcSpec], settings: Settings) -> int:
    """Start `procs`, release the replay once the nodes are up, supervise until the flush
    policy (or a failure, or a signal) says stop, stop everything; the exit code."""
    stop = {"signal": None}

    def on_signal(signum, _frame):
        if stop["signal"] is None:
            stop["signal"] = signum

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    width = max(len(p.name) for p in procs)
    children: list[Child] = []
    rc = EXIT_OK
    watcher = None
    steps = BagStepCount(settings.flush_complete_bag) if settings.flush_complete_bag else None
    try:
        replay_spec = [p for p in procs if p.kind == "replay"]
        others = [p for p in procs if p.kind != "replay"]
        if replay_spec:
            try:
                watcher = GraphWatcher(settings.flush_topics)
            except Exception as exc:  # noqa: BLE001 - fall back to the fixed grace period
                say(f"warning: cannot watch the ROS graph ({exc}); fixed startup delay and grace period only")
        for spec in others:
            say(f"starting {spec.name}: {shlex.join(spec.command)}")
            children.append(Child(spec, width))
        # The replay starts with the nodes and is released once they are up: its own start-up and
        # DDS discovery (1-3 s here) then overlap theirs instead of following them.
        early = bool(replay_spec and others and watcher is not None)
        if early:
            for spec in replay_spec:
                spec.command = _insert_before_ros_args(spec.command, ["--start-on-stdin"])
                say(f"starting {spec.name} (released when the nodes are up): {shlex.join(spec.command)}")
                children.append(Child(spec, width, stdin_pipe=True))
        if replay_spec and watcher is not None:
            _wait_until_up(watcher, others, children, settings.startup_timeout, stop)
        end = time.monotonic() + (settings.startup_delay if replay_spec and others else 0)
        while time.monotonic() < end and stop["signal"] is None:
            time.sleep(0.05)
        if stop["signal"] is None:
            if early:
                for c in children:
                    if c.spec.kind == "replay":
                        say(f"releasing {c.spec.name}")
                        c.release()
            else:
                for spec in replay_spec:
                    say(f"starting {spec.name}: {shlex.join(spec.command)}")
                    children.append(Child(spec, width))
        rc = _supervise(children, FlushPolicy(settings, watcher, steps), stop)
    finally:
        stop_all(children, settings.shutdown_timeout)
        if watcher is not None:
            watcher.close()
        for s, h in old.items():
            signal.signal(s, h)
    for c in children:
        code = c.poll()
        say(f"{c.spec.name}: {describe_rc(code) if code is not None else 'still running?'}")
    if stop["signal"] is not None:
        rc = 128 + stop["signal"]
    say(f"exit {rc}")
    return rc


def _wait_until_up(watcher: GraphWatcher, others: list[ProcSpec], children: list[Child], timeout: float,
                   stop: dict) -> None:
    """Until every node is in the graph (and the recorder subscribed), a required child died,
    a signal came, or `timeout` s passed."""
    deadline = time.monotonic() + timeout
    waiting = watcher.missing(others)
    while waiting and time.monotonic() < deadline and stop["signal"] is None:
        if any(c.poll() is not None and c.spec.required for c in children):
            return  # reported by the supervision loop
        time.sleep(0.1)
        waiting = watcher.missing(others)
    if not waiting:
        say(f"all nodes up after {timeout - (deadline - time.monotonic()):.1f} s")
    elif stop["signal"] is None:
        say(f"warning: not ready after {timeout:g} s: {', '.join(waiting)}; starting the replay anyway")


def _supervise(children: list[Child], policy: FlushPolicy, stop: dict) -> int:
    """Watch the children until the flush policy says done, a required one dies, the replay
    fails, or a signal comes; the exit code."""
    replay = next((c for c in children if c.spec.kind == "replay"), None)
    while True:
        if stop["signal"] is not None:
            say(f"{signal.Signals(stop['signal']).name} received: stopping all processes")
            return 128 + stop["signal"]
        for c in children:
            code = c.poll()
            if code is None or c is replay:
                continue
            if c.spec.required:
                say(f"error: {c.spec.name} died unexpectedly ({describe_rc(code)}); stopping the pipeline")
                return EXIT_FAILED
            if not c.reported:
                c.reported = True
                say(f"{c.spec.name} (not required) ended: {describe_rc(code)}")
        if replay is not None and policy.finish_at is None and replay.poll() is not None:
            code = replay.poll()
            if code != 0:
                say(f"error: replay failed ({describe_rc(code)}); stopping the pipeline")
                return EXIT_FAILED
            policy.replay_ended(time.monotonic())
        if replay is None and all(c.poll() is not None for c in children):
            return EXIT_OK
        if policy.done(time.monotonic()):
            return EXIT_OK
        time.sleep(0.05)
