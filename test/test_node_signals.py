"""SIGINT and SIGTERM stop every node, whenever they come: while it starts up (imports, model
load), while idle, and while data flows (a max-rate replay: fits, steps, windows). The
moments are random (the seed is printed); each node must exit by itself, without a
traceback, within a generous wait."""
from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from lifecycle_rig import CONFIG, NODES, Rig, node_env

REPO = Path(__file__).resolve().parents[1]
BAG = REPO / "bags" / "hexagonal_prism_h175_t4__c05__r0"
EXIT_WAIT_S = 20.0   # generous: the requirement is 2 s; this only bounds a hung node
SIGNALS = (signal.SIGINT, signal.SIGTERM)


def seeded() -> random.Random:
    seed = int(os.environ.get("CMLF_SIGNAL_SEED", random.SystemRandom().randrange(10**6)))
    print(f"signal moments seed: {seed} (CMLF_SIGNAL_SEED={seed} repeats them)")
    return random.Random(seed)


def stop(proc: subprocess.Popen, sig: int) -> tuple[int | None, str]:
    """Signal `proc`; (exit code, output), exit code None if it had to be killed."""
    proc.send_signal(sig)
    try:
        out, _ = proc.communicate(timeout=EXIT_WAIT_S)
        return proc.returncode, out or ""
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
        return None, out or ""


def test_signal_at_a_random_moment_of_start_up_or_idle():
    rnd = seeded()
    env = node_env()
    failures = []
    for name in NODES:
        for sig in SIGNALS:
            delay = rnd.uniform(0.0, 4.0)   # imports, rclpy.init, model load, or already spinning
            proc = subprocess.Popen([sys.executable, "-m", "cmlf_ros.nodes.launch", name, "--ros-args", "-p",
                                     "use_sim_time:=true"], env=env, stdout=subprocess.PIPE,
                                    stderr=subprocess.STDOUT, text=True)
            time.sleep(delay)
            code, out = stop(proc, sig)
            # 0: stopped by rclpy; 128 + N: by the launcher during the imports; -N: by the signal
            # itself, before the interpreter got to any handler. A SIGINT in the first few tens of
            # milliseconds lands while CPython itself is still starting (importing site or runpy,
            # before any module of the suite runs): the interpreter then exits 1 with its own
            # KeyboardInterrupt, which no code of the suite can catch
            interpreter_start = (code == 1 and out.rstrip().endswith("KeyboardInterrupt") and "cmlf_ros" not in out
                                 and ("Could not import runpy module" in out or "init_import_site" in out))
            if code is None or (code not in (0, 128 + sig, -sig) and not interpreter_start) or \
                    ("Traceback" in out and not interpreter_start):
                failures.append(f"{name} {sig.name} after {delay:.2f} s: exit {code}\n{out[-2000:]}")
    assert not failures, "\n---\n".join(failures)


def test_signal_while_data_flows(tmp_path):
    rnd = seeded()
    rig = Rig(tmp_path)
    procs = {name: p for name, (p, _) in rig.procs.items()}
    try:
        rig.wait_up()
        replay = subprocess.Popen(
            [sys.executable, "-m", "cmlf_ros.tools.replay", str(BAG), "--rate", "0", "-q",
             "--qos-profile-overrides-path", str(CONFIG / "replay_qos_lossless.yaml"),
             # every input topic matched, as Rig.play waits: at max rate a subscription that is
             # discovered late (a loaded machine) misses the episode's first messages
             "--wait-for-subscribers", "/camera/points", "/tactile/left/state", "/tactile/right/state",
             "/gripper/action:4", "--wait-timeout", "30", "--delay", "0.5"],
            env=rig.env, stdout=subprocess.DEVNULL, stderr=open(tmp_path / "replay.log", "w"))
        # until the first belief: every node is busy with the episode by then
        end = time.monotonic() + 120
        while rig.collector.count() == 0 and time.monotonic() < end and replay.poll() is None:
            time.sleep(0.05)
        if rig.collector.count() == 0:
            replay.kill()
            pytest.fail(f"no belief from the replay (replay exit {replay.wait()}): "
                        f"{(tmp_path / 'replay.log').read_text()[-2000:]}")
        time.sleep(rnd.uniform(0.0, 2.0))
        order = list(NODES)
        rnd.shuffle(order)
        sent, at = {}, {}
        for name in order:      # one signal each, a random one, a random moment apart
            sent[name] = rnd.choice(SIGNALS)
            at[name] = time.monotonic()
            procs[name].send_signal(sent[name])
            time.sleep(rnd.uniform(0.0, 0.5))
        codes, took = {}, {}
        end = time.monotonic() + EXIT_WAIT_S
        while len(codes) < len(order) and time.monotonic() < end:
            for name in order:
                if name not in codes and procs[name].poll() is not None:
                    codes[name], took[name] = procs[name].returncode, time.monotonic() - at[name]
            time.sleep(0.01)
        codes.update({n: None for n in order if n not in codes})
        print("exit after the signal (s):", {n: round(t, 2) for n, t in took.items()})
        replay.send_signal(signal.SIGINT)
        replay.wait(timeout=30)
    finally:
        rig.close()
    logs = {name: rig.log(name) for name in NODES}
    bad = {n: (sent[n].name, codes[n]) for n in NODES
           if codes[n] is None or codes[n] not in (0, 128 + sent[n], -sent[n])}
    assert not bad, f"nodes that did not stop cleanly: {bad}\n" + "\n".join(logs[n][-2000:] for n in bad)
    tb = [n for n in NODES if "Traceback" in logs[n]]
    assert not tb, "\n".join(f"--- {n}\n{logs[n][-3000:]}" for n in tb)
