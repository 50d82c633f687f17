"""A Linux PM QoS CPU latency request, held by the real-time processes while they run.

While a process keeps /dev/cpu_dma_latency open with a value written to it, the kernel keeps
every CPU's idle state within that exit latency [us]; with 0 an idle CPU polls instead of
halting (the usual set-up of real-time control loops, as cyclictest does). Why here: a robot
process is idle between camera frames (33 ms at 30 Hz), and a CPU woken from a halt runs the
next milliseconds slowly (on a virtual CPU the host gives its core away meanwhile), so a frame
then costs up to twice its back-to-back time (docs/results.md, the loop's latency). The cost
is power: idle CPUs stay busy while the request is held. The request ends when the file is
closed, also when the process dies, so nothing outlives the run. Making it needs write access
to the device (root on most systems); without it the process says so once and runs as it is.
"""

from __future__ import annotations

import os
import struct
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from fovguard.common.config import RuntimeConfig

DEVICE = Path("/dev/cpu_dma_latency")
NO_REQUEST = -1  # runtime.cpu_latency_us value that makes no request


@contextmanager
def cpu_latency_request(latency_us: int, device: Path = DEVICE) -> Iterator[str]:
    """Hold a request for at most latency_us microseconds of CPU wake-up latency while the block
    runs. Yields "held", or the one-line reason the request could not be made; never raises."""
    try:
        fd = os.open(device, os.O_WRONLY)
    except OSError as err:
        yield f"cannot open {device}: {err.strerror}"
        return
    try:
        os.write(fd, struct.pack("=i", int(latency_us)))
        status = "held"
    except OSError as err:
        status = f"cannot write {device}: {err.strerror}"
    try:
        yield status
    finally:
        os.close(fd)


@contextmanager
def realtime_cpu_latency(runtime: RuntimeConfig, who: str, device: Path = DEVICE) -> Iterator[str]:
    """The request a process of the run makes: runtime.cpu_latency_us on the real-time clock,
    none in lockstep (no deadline to meet) or when set to NO_REQUEST. Yields "held", "none" or
    the reason it failed, which is also printed once to stderr, prefixed by who."""
    if runtime.clock != "realtime" or runtime.cpu_latency_us == NO_REQUEST:
        yield "none"
        return
    with cpu_latency_request(runtime.cpu_latency_us, device) as status:
        if status != "held":
            print(f"{who}: no CPU latency request ({status}); idle CPUs may halt between frames", file=sys.stderr)
        yield status
