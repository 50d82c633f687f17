"""`fovguard bench loop`: the distributed control loop in real time, and the bus's own overhead.

1. A local real-time run (`fovguard launch`, no recording): e2e_ms {p50, p99} from a camera
   frame's publication to the arrival at the simulator of the command that answers it (one
   clock), skipped_frames (frames the agents replaced before processing them), realtime_factor
   (simulated seconds / wall seconds), and per follower where the time goes: compute (frame
   received -> command published) and, inside it, the estimator's estimate() call and its
   MLP, tracker and depth parts.
2. bus_over_raw: for the same camera payload, median latency of Bus.publish -> decoded,
   validated handler over median latency of a raw Zenoh put -> callback, both over loopback
   sessions in this process, measured interleaved so that machine noise hits both alike,
   under the CPU latency request the run's processes make (deploy.cpu_latency; its status is
   in cpu_latency), and again without it (`bus_over_raw_without_cpu_latency_request`): CPUs
   that stay awake make raw Zenoh about three times faster, the bus's decode less so.
3. security: the same run with mutual TLS and access control (the default) and with --insecure,
   alternated (insecure, secure, secure, insecure, ... over --pairs), the medians of each side's e2e
   p50 and p99 and their ratios (goals: p50 <= 1.10, p99 <= 1.20), and session_setup_ms: opening a
   hub and a robot session until the first sample arrives, median of five, with TLS and with TCP;
   frame_tls_over_tcp: one camera frame's trip hub -> robot over TLS against TCP, interleaved as in 2.
   The reported run above is the last secure one.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import threading
import time

import numpy as np
import zenoh

from fovguard.common.bus import Bus
from fovguard.common.config import BusConfig, ConfigError
from fovguard.common.keys import Keys
from fovguard.common.messages import Camera
from fovguard.common.security import Topology, session_security
from fovguard.deploy.cpu_latency import realtime_cpu_latency
from fovguard.deploy.keys import make_keys
from fovguard.deploy.processes import free_port

FOLLOWER_TIMINGS = ("compute_p50_ms", "compute_p99_ms", "estimate_p50_ms", "estimate_p99_ms",
                    "estimate_mlp_p50_ms", "estimate_tracker_p50_ms", "estimate_depth_p50_ms")
HELP = "real-time 3-robot loop: e2e latency, skipped frames, real-time factor, bus overhead vs raw Zenoh"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robots", type=int, default=3)
    p.add_argument("--duration", type=float, default=20.0, help="simulated seconds of the real-time run")
    p.add_argument("--estimator", choices=("learned", "oracle"), default="oracle")
    p.add_argument("--model", help="bearing MLP file for --estimator learned")
    p.add_argument("--samples", type=int, default=400, help="messages per side for bus_over_raw")
    p.add_argument("--pairs", type=int, default=2, help="secure/insecure run pairs, alternated (default 2)")
    p.add_argument("--config", help="TOML configuration file")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override (repeatable)")


def bus_vs_raw(payload: Camera, samples: int) -> dict:
    """Median publish-to-handler latency [ms] of the bus and of raw Zenoh for one payload."""
    cfg = BusConfig(hub=f"tcp/127.0.0.1:{free_port()}", run="benchraw")
    tx, rx = Bus(cfg, "hub", "tx"), Bus(cfg, "node", "rx")
    try:
        got = threading.Event()
        arrived = [0.0]

        def stamp(*_: object) -> None:
            arrived[0] = time.perf_counter()
            got.set()

        raw_key, bus_key = "fovguard/benchraw/raw", tx.keys.camera(1)
        rx.session.declare_subscriber(raw_key, lambda s: stamp(s.payload.to_bytes()))
        rx.subscribe(bus_key, Camera, stamp)
        raw_pub = tx.session.declare_publisher(raw_key, express=True, congestion_control=zenoh.CongestionControl.BLOCK)
        data = payload.encode()
        time.sleep(0.5)

        def once(send) -> float:
            got.clear()
            t0 = time.perf_counter()
            send()
            if not got.wait(2.0):
                return float("nan")
            return 1e3 * (arrived[0] - t0)

        raw, bus = [], []
        for k in range(samples + 20):
            pair = [("raw", lambda: raw_pub.put(data)), ("bus", lambda: tx.publish(bus_key, payload))]
            for name, send in pair if k % 2 else pair[::-1]:
                ms = once(send)
                if k >= 20:  # warm-up
                    (raw if name == "raw" else bus).append(ms)
        raw_pub.undeclare()
        raw = [x for x in raw if x == x]
        bus = [x for x in bus if x == x]
        r, b = statistics.median(raw), statistics.median(bus)
        return {"raw_ms_p50": r, "bus_ms_p50": b, "ratio": b / r, "payload_bytes": len(data), "samples": len(raw)}
    finally:
        rx.close()
        tx.close()


def session_setup_ms(secure: bool, reps: int = 5) -> dict:
    """Medians [ms] of opening a hub session, then a robot's session (with TLS and access control, or plain
    TCP), then until a sample of the hub's reaches the robot; keys are loaded and checked inside the spans."""
    parts: dict[str, list[float]] = {"hub_open": [], "robot_open": [], "first_sample": [], "total": []}
    with tempfile.TemporaryDirectory(prefix="fovguard-bench-setup-") as d:
        if secure:
            make_keys(d, 1)
        for _ in range(reps):
            cfg = BusConfig(hub=f"tcp/127.0.0.1:{free_port()}", run="benchsetup")
            keys = Keys(cfg.run)
            t0 = time.perf_counter()
            hub = Bus(cfg, "hub", "sim", security=session_security(d, keys, Topology("sim", 1)) if secure else None)
            t1 = time.perf_counter()
            node = Bus(cfg, "node", "robot/0",
                       security=session_security(d, keys, Topology("robot", robot=0)) if secure else None)
            t2 = time.perf_counter()
            got = threading.Event()
            node.subscribe_raw(keys.clock(), lambda *_: got.set())
            while not got.is_set() and time.perf_counter() - t2 < 10.0:
                hub.put_raw(keys.clock(), b"x")
                got.wait(0.002)
            t3 = time.perf_counter() if got.is_set() else float("nan")
            for name, ms in zip(parts, (t1 - t0, t2 - t1, t3 - t2, t3 - t0)):
                parts[name].append(1e3 * ms)
            node.close()
            hub.close()
    return {name: round(statistics.median(v), 2) for name, v in parts.items()}


def tls_vs_tcp(payload: Camera, samples: int) -> dict:
    """Median publish-to-handler latency [ms] of one camera frame from a hub to a robot over mutual TLS with
    access control and over TCP, measured interleaved in this process (machine noise hits both alike)."""
    with tempfile.TemporaryDirectory(prefix="fovguard-bench-tls-") as d:
        make_keys(d, 2)
        keys, buses, times = Keys("benchtls"), [], {True: [], False: []}
        try:
            pairs = {}
            for secure in (True, False):
                cfg = BusConfig(hub=f"tcp/127.0.0.1:{free_port()}", run=keys.run)
                hub, robot = Topology("sim", 2), Topology("robot", robot=1, leader=0)
                tx = Bus(cfg, "hub", "sim", security=session_security(d, keys, hub) if secure else None)
                rx = Bus(cfg, "node", "robot/1", security=session_security(d, keys, robot) if secure else None)
                buses += [rx, tx]
                got = threading.Event()
                rx.subscribe(keys.camera(1), Camera, lambda _m, got=got: got.set())
                pairs[secure] = (tx, got)
            time.sleep(0.5)
            for k in range(samples + 20):
                for secure in ((True, False) if k % 2 else (False, True)):
                    tx, got = pairs[secure]
                    got.clear()
                    t0 = time.perf_counter()
                    tx.publish(keys.camera(1), payload)
                    if got.wait(2.0) and k >= 20:  # after a warm-up
                        times[secure].append(1e3 * (time.perf_counter() - t0))
        finally:
            for b in buses:
                b.close()
    tls, tcp = statistics.median(times[True]), statistics.median(times[False])
    return {"tls_ms_p50": tls, "tcp_ms_p50": tcp, "ratio": tls / tcp, "samples": min(map(len, times.values()))}


def _launch(args: argparse.Namespace, secure: bool) -> tuple[dict, argparse.Namespace]:
    """One real-time run: its metrics and its launch arguments."""
    from fovguard.deploy.launch import add_launch_arguments, launch

    with tempfile.TemporaryDirectory(prefix="fovguard-bench-loop-") as out:
        p = argparse.ArgumentParser()
        add_launch_arguments(p)
        argv = ["--robots", str(args.robots), "--duration", str(args.duration), "--estimator", args.estimator,
                "--no-rrd", "--out", out, *([] if secure else ["--insecure"])]
        if args.model:
            argv += ["--model", args.model]
        if args.config:
            argv += ["--config", args.config]
        for item in args.set:
            argv += ["--set", item]
        largs = p.parse_args(argv)
        return launch(largs), largs


def _security_cost(runs: dict[bool, list[dict]]) -> dict:
    """Medians of each side's e2e p50 and p99 and the secure / insecure ratios."""
    side = {}
    for secure, ms in runs.items():
        p50 = [m["e2e_ms"]["p50"] for m in ms if m["e2e_ms"]["p50"] is not None]
        p99 = [m["e2e_ms"]["p99"] for m in ms if m["e2e_ms"]["p99"] is not None]
        side["secure" if secure else "insecure"] = {
            "e2e_p50_ms": statistics.median(p50) if p50 else None,
            "e2e_p99_ms": statistics.median(p99) if p99 else None,
            "runs": [{**m["e2e_ms"], "completed": m["completed"]} for m in ms],
            "fov_violation_steps": [[p["fov_violation_steps"] for p in m["pairs"]] for m in ms]}
    out = dict(side)
    for q in ("p50", "p99"):
        a, b = side["secure"][f"e2e_{q}_ms"], side["insecure"][f"e2e_{q}_ms"]
        out[f"e2e_{q}_ratio"] = a / b if a and b else None
    out["session_setup_ms"] = {"tls": session_setup_ms(True), "tcp": session_setup_ms(False)}
    out["goals"] = {"e2e_p50_ratio_max": 1.10, "e2e_p99_ratio_max": 1.20}
    return out


def run(args: argparse.Namespace) -> dict:

    from fovguard.deploy.arguments import config_from_args

    if args.pairs < 1:
        raise ConfigError(f"--pairs must be at least 1, got {args.pairs}")
    runs: dict[bool, list[dict]] = {False: [], True: []}
    for k in range(args.pairs):  # insecure, secure, secure, insecure, ...: a drift of the machine hits both
        for secure in ((False, True) if k % 2 == 0 else (True, False)):
            m, largs = _launch(args, secure)
            runs[secure].append(m)
            if secure:
                reported, rargs = m, largs
    m, largs = reported, rargs

    cfg = config_from_args(largs)
    cam = cfg.camera
    rng = np.random.default_rng(0)
    payload = Camera.from_arrays(1, 0, 0.0, rng.integers(0, 256, (cam.height_px, cam.width_px, 3), dtype=np.uint8),
                                 rng.uniform(0.6, 8.0, (cam.height_px, cam.width_px)).astype(np.float32))
    with realtime_cpu_latency(cfg.runtime, "fovguard bench loop") as cpu_latency:
        over = bus_vs_raw(payload, args.samples)
        frame = tls_vs_tcp(payload, args.samples)
    # again without the request (CPUs may halt between two messages), unless none was held
    idle = bus_vs_raw(payload, args.samples) if cpu_latency == "held" else over
    return {
        "e2e_ms": m["e2e_ms"],
        "skipped_frames": m["skipped_frames"],
        "realtime_factor": m["realtime_factor"],
        "bus_over_raw": over["ratio"],
        "bus_over_raw_detail": over,
        "bus_over_raw_without_cpu_latency_request": idle["ratio"],
        "bus_over_raw_without_cpu_latency_request_detail": idle,
        "robots": args.robots,
        "estimator": args.estimator,
        "camera": {"width_px": cam.width_px, "height_px": cam.height_px, "rate_hz": cam.rate_hz},
        "fov_violation_steps": [p["fov_violation_steps"] for p in m["pairs"]],
        "followers_ms": {name: {k: round(c[k], 2) for k in FOLLOWER_TIMINGS if k in c}
                         for name, c in sorted(m["counters"].items())
                         if name.startswith("robot/") and name != "robot/0"},
        "completed": m["completed"],
        "security": {**_security_cost(runs), "frame_tls_over_tcp": frame},
        "cpu_latency": {"requested_us": cfg.runtime.cpu_latency_us, "status": cpu_latency},
        "goals": {"e2e_p50_ms": 15.0, "e2e_p99_ms": 40.0, "skipped_frames": 0, "realtime_factor_min": 0.98,
                  "bus_over_raw_max": 1.2},
    }
