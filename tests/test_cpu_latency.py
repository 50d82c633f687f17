"""The PM QoS CPU latency request of the real-time processes (deploy.cpu_latency)."""

import os
import struct
from pathlib import Path

import pytest

from fovguard.common.config import RuntimeConfig
from fovguard.deploy.cpu_latency import DEVICE, NO_REQUEST, cpu_latency_request, realtime_cpu_latency


def test_the_request_writes_the_latency_as_a_native_int32_and_closes_the_file(tmp_path):
    dev = tmp_path / "dev"
    dev.write_bytes(b"")
    fds_before = set(os.listdir("/proc/self/fd"))
    with cpu_latency_request(7, dev) as status:
        assert status == "held"
        assert dev.read_bytes() == struct.pack("=i", 7)
        assert len(set(os.listdir("/proc/self/fd")) - fds_before) == 1  # held open while the block runs
    assert set(os.listdir("/proc/self/fd")) == fds_before  # and released after it


def test_a_device_that_cannot_be_opened_or_written_gives_a_reason_not_an_exception(tmp_path):
    with cpu_latency_request(0, tmp_path / "absent") as status:
        assert status.startswith("cannot open") and "absent" in status
    with cpu_latency_request(0, tmp_path) as status:  # a directory
        assert status.startswith("cannot open")
    with cpu_latency_request(0, Path("/dev/full")) as status:  # every write fails with ENOSPC
        assert status.startswith("cannot write /dev/full")


def test_only_the_real_time_clock_makes_a_request_and_a_failure_is_said_once(tmp_path, capsys):
    absent = tmp_path / "absent"
    for runtime in (RuntimeConfig(clock="lockstep"), RuntimeConfig(cpu_latency_us=NO_REQUEST)):
        with realtime_cpu_latency(runtime, "agent 1", absent) as status:
            assert status == "none"
    assert capsys.readouterr().err == ""
    with realtime_cpu_latency(RuntimeConfig(), "agent 1", absent) as status:
        assert status.startswith("cannot open")
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("agent 1: no CPU latency request (cannot open")


@pytest.mark.skipif(not os.access(DEVICE, os.R_OK | os.W_OK), reason=f"{DEVICE} is absent or not ours to write")
def test_the_kernel_applies_the_request_while_it_is_held():
    def current() -> int:
        return struct.unpack("=i", DEVICE.read_bytes()[:4])[0]

    before = current()
    with cpu_latency_request(0) as status:
        assert status == "held" and current() == 0
    assert current() == before
