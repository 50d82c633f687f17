"""Faults in a running chain of real processes: garbage on every subscribed key, a killed robot."""

import json
import os
import signal
import subprocess
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from conftest import CLI, SHORT, free_port, wait_until
from fovguard.common.bus import Bus
from fovguard.common.config import BusConfig
from fovguard.common.messages import Camera, Clock, CmdVel, Diag, Odom, State, Stats, Truth
from fovguard.common.recording import verify
from fovguard.deploy.cpu_latency import DEVICE


def _launch(tmp_path: Path, run: str, port: int, duration: float, rrd: bool = False) -> subprocess.Popen:
    cfg = tmp_path / "short.toml"
    cfg.write_text(SHORT)
    cmd = [*CLI, "launch", "--robots", "3", "--controller", "cbf",
           "--estimator", "oracle", "--duration", str(duration), "--lockstep", "--config", str(cfg),
           "--run", run, "--port", str(port),
           *([] if rrd else ["--no-rrd"]), "--insecure", "--out", str(tmp_path / "out")]  # the injector has no key
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


@contextmanager
def injected_chain(tmp_path: Path, name: str, duration: float, lossless: bool = False) -> Iterator[tuple[Bus, dict]]:
    """A 3-robot lockstep chain (`_launch`) and a keyless Bus `name` on it; yields (bus, metrics),
    the metrics dict filled with the run's metrics.json once the launch has exited 0."""
    run, port = f"{name}{os.getpid()}", free_port()
    proc = _launch(tmp_path, run, port, duration)
    bus = Bus(BusConfig(run=run, connect=(f"tcp/127.0.0.1:{port}",)), "node", name, timeout_s=30, lossless=lossless)
    metrics: dict = {}
    try:
        yield bus, metrics
        out, _ = proc.communicate(timeout=300)
    finally:
        bus.close()
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out[-2000:]
    metrics.update(json.loads((tmp_path / "out" / "metrics.json").read_text()))


def _watch_clock(bus: Bus) -> list:
    ticks = []
    bus.subscribe(bus.keys.clock(), Clock, lambda m: ticks.append(m) if m.state == "running" else None)
    return ticks


def _bad_payloads(cls, example: bytes, rng: np.random.Generator) -> list[bytes]:
    """Random bytes, a truncated valid message of the key's type, and a valid message of another kind."""
    if cls is not Stats:
        other = Stats(source="x", stamp=0.0, counters={}).encode()
    else:
        other = Clock(seq=0, stamp=0.0, state="done", clock="lockstep", inc=1, end=8.0).encode()
    return [rng.bytes(int(rng.integers(1, 300))), example[: int(rng.integers(1, len(example)))], other]


def test_garbage_on_every_subscribed_key_is_dropped_and_counted_while_the_chain_runs(tmp_path):
    with injected_chain(tmp_path, "garbage", 8.0) as (bus, m):
        ticks = _watch_clock(bus)
        assert wait_until(lambda: len(ticks) > 5, 90), "the chain never started"
        k, rng = bus.keys, np.random.default_rng(0)
        cam = Camera.from_arrays(1, 0, 0.0, np.zeros((120, 160, 3), np.uint8), np.ones((120, 160), np.float32)).encode()
        targets = [(k.truth(), Truth, Truth(seq=0, stamp=0.0, poses=((0, 0, 0),) * 3, visible=(False,) * 3).encode()),
                   (k.clock(), Clock, Clock(seq=0, stamp=0.0, state="done", clock="lockstep", inc=1, end=8.0).encode()),
                   (k.stats("robot/1"), Stats, Stats(source="robot/1", stamp=0.0, counters={"a": 1}).encode())]
        for i in range(3):
            targets += [(k.camera(i), Camera, cam), (k.odom(i), Odom, Odom(robot=i, seq=0, stamp=0, x=0, y=0, theta=0,
                                                                           v=0, omega=0).encode()),
                        (k.cmd_vel(i), CmdVel, CmdVel(robot=i, seq=0, stamp=0, v=0, omega=0).encode()),
                        (k.state(i), State, State(robot=i, seq=0, stamp=0, v=0, omega=0, theta=0, inc=1).encode())]
        targets += [(k.diag(i), Diag, b"\x81\xa2_v\x01") for i in (1, 2)]
        sent = 0
        for _ in range(15):
            for key, cls, example in targets:
                for payload in _bad_payloads(cls, example, rng):
                    bus.put_raw(key, payload)
                    sent += 1
            time.sleep(0.1)
    assert m["completed"] and all(c == 0 for c in m["exit_codes"].values())
    # Every injected payload reached at least one subscriber and was rejected there (none was delivered).
    assert m["links"]["rejected_payloads"] >= sent
    per = m["counters"]
    for name in ("sim", "robot/0", "robot/1", "robot/2"):
        assert per[name]["rejected_payloads"] > 0, name
    assert m["handler_errors"] == 0
    assert [p["fov_violation_steps"] for p in m["pairs"]] == [0, 0]
    assert per["robot/2"]["processed"] >= 0.95 * per["sim"]["ticks"]  # it kept stepping through the garbage


def _pid_of(run: str, robot: int) -> int:
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            argv = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        args = [a.decode(errors="replace") for a in argv]
        if "agent" in args and run in args and "--id" in args and args[args.index("--id") + 1] == str(robot):
            return int(d.name)
    raise LookupError(f"no agent process for robot {robot} of run {run}")


def test_a_killed_robot_does_not_take_the_others_down_and_its_follower_stops(tmp_path):
    run, port = f"kill{os.getpid()}", free_port()
    proc = _launch(tmp_path, run, port, 10.0, rrd=True)
    bus = Bus(BusConfig(run=run, connect=(f"tcp/127.0.0.1:{port}",)), "node", "watcher", timeout_s=30)
    try:
        ticks = _watch_clock(bus)
        assert wait_until(lambda: ticks and ticks[-1].stamp > 3.0, 120), "the chain never reached t = 3 s"
        os.kill(_pid_of(run, 1), signal.SIGKILL)
        killed_at = ticks[-1].stamp
        out, _ = proc.communicate(timeout=300)
    finally:
        bus.close()
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1, out[-2000:]  # a process died: the run is reported, but not as completed
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert not m["completed"] and m["exit_codes"]["robot/1"] == -signal.SIGKILL
    assert m["exit_codes"]["sim"] == 0 and m["exit_codes"]["robot/0"] == 0 and m["exit_codes"]["robot/2"] == 0
    rec = np.load(tmp_path / "out" / "record.npz")
    t, poses, modes = rec["t"], rec["poses"], rec["mode"]
    assert t[-1] > killed_at + 5.0  # the run went on
    last = t >= t[-1] - 2.0
    moved = np.linalg.norm(poses[last][-1, :, :2] - poses[last][0, :, :2], axis=1)
    assert moved[0] > 0.4  # the leader keeps driving its route
    assert moved[1] < 1e-6  # the dead robot's commands timed out: the sim stopped it
    assert moved[2] < 0.01  # its follower stopped
    reported = modes[:, 1][modes[:, 1] != "no_diag"]  # the very last tick's diag may miss the shutdown
    assert reported[-1] == "stale_stop"  # ... because its leader's state went stale
    assert m["pairs"][1]["fov_violation_steps"] == 0  # and stopped safely: robot 1 stays in view
    assert verify(tmp_path / "out" / "run.rrd")  # the survivors' and the dead robot's streams, merged


def _processes_of(run: str) -> list[int]:
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if run.encode() in (d / "cmdline").read_bytes().split(b"\0"):
                    pids.append(int(d.name))
            except OSError:
                pass
    return pids


def _holds_cpu_latency(pid: int) -> bool:
    """Whether process pid has the PM QoS device open."""
    fds = Path(f"/proc/{pid}/fd")
    return any(os.path.realpath(fd) == str(DEVICE) for fd in fds.iterdir())


def test_ctrl_c_on_the_launcher_stops_every_process_and_still_reports(tmp_path):
    run, port = f"sigint{os.getpid()}", free_port()
    cfg = tmp_path / "short.toml"
    cfg.write_text(SHORT)
    proc = subprocess.Popen([*CLI, "launch", "--robots", "3", "--estimator", "oracle",
                             "--duration", "600", "--config", str(cfg), "--run", run, "--port", str(port),
                             "--no-rrd", "--insecure", "--out", str(tmp_path / "out")], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    bus = Bus(BusConfig(run=run, connect=(f"tcp/127.0.0.1:{port}",)), "node", "watcher", timeout_s=30)
    try:
        ticks = _watch_clock(bus)
        assert wait_until(lambda: ticks and ticks[-1].stamp > 1.0, 120), "the chain never started"
        assert len(_processes_of(run)) == 5  # launcher, sim, three robots
        if os.access(DEVICE, os.W_OK):  # on the real-time clock sim and robots hold a CPU latency request
            assert sorted(_holds_cpu_latency(pid) for pid in _processes_of(run)) == [False] + [True] * 4
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=60)
    finally:
        bus.close()
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, out[-2000:]
    assert wait_until(lambda: not _processes_of(run), 10), "orphaned processes"
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert m["interrupted"] and not m["completed"] and m["duration_s"] > 1.0
    assert all(c == 0 for c in m["exit_codes"].values())  # every child shut down cleanly on the signal
