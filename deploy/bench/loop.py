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
"""

from __future__ import annotations

import argparse
import socket
import statistics
import tempfile
import threading
import time

import numpy as np
import zenoh

from common.bus import Bus
from common.config import BusConfig
from common.messages import Camera
from deploy.cpu_latency import realtime_cpu_latency

FOLLOWER_TIMINGS = ("compute_p50_ms", "compute_p99_ms", "estimate_p50_ms", "estimate_p99_ms",
                    "estimate_mlp_p50_ms", "estimate_tracker_p50_ms", "estimate_depth_p50_ms")
HELP = "real-time 3-robot loop: e2e latency, skipped frames, real-time factor, bus overhead vs raw Zenoh"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robots", type=int, default=3)
    p.add_argument("--duration", type=float, default=20.0, help="simulated seconds of the real-time run")
    p.add_argument("--estimator", choices=("learned", "oracle"), default="oracle")
    p.add_argument("--model", help="bearing MLP file for --estimator learned")
    p.add_argument("--samples", type=int, default=400, help="messages per side for bus_over_raw")
    p.add_argument("--config", help="TOML configuration file")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override (repeatable)")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def bus_vs_raw(payload: Camera, samples: int) -> dict:
    """Median publish-to-handler latency [ms] of the bus and of raw Zenoh for one payload."""
    cfg = BusConfig(hub=f"tcp/127.0.0.1:{_free_port()}", run="benchraw")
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


def run(args: argparse.Namespace) -> dict:
    from deploy.commands.launch import add_arguments as launch_arguments
    from deploy.launch import launch

    with tempfile.TemporaryDirectory(prefix="fovguard-bench-loop-") as out:
        p = argparse.ArgumentParser()
        launch_arguments(p)
        argv = ["--robots", str(args.robots), "--duration", str(args.duration), "--estimator", args.estimator,
                "--no-rrd", "--out", out]
        if args.model:
            argv += ["--model", args.model]
        if args.config:
            argv += ["--config", args.config]
        for item in args.set:
            argv += ["--set", item]
        largs = p.parse_args(argv)
        m = launch(largs)
    from deploy.launch import config_from_args

    cfg = config_from_args(largs)
    cam = cfg.camera
    rng = np.random.default_rng(0)
    payload = Camera.from_arrays(1, 0, 0.0, rng.integers(0, 256, (cam.height_px, cam.width_px, 3), dtype=np.uint8),
                                 rng.uniform(0.6, 8.0, (cam.height_px, cam.width_px)).astype(np.float32))
    with realtime_cpu_latency(cfg.runtime, "fovguard bench loop") as cpu_latency:
        over = bus_vs_raw(payload, args.samples)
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
                         for name, c in sorted(m["counters"].items()) if name.startswith("robot/") and name != "robot/0"},
        "completed": m["completed"],
        "cpu_latency": {"requested_us": cfg.runtime.cpu_latency_us, "status": cpu_latency},
        "goals": {"e2e_p50_ms": 15.0, "e2e_p99_ms": 40.0, "skipped_frames": 0, "realtime_factor_min": 0.98,
                  "bus_over_raw_max": 1.2},
    }
