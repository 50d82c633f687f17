"""The sim, the leader and two followers in four network namespaces ("hosts") joined by veth
pairs on a bridge work as one chain. Addresses 10.213.0.x exist only inside namespaces the test
creates; nothing is sent anywhere else. Needs root and iproute2; skipped with the reason otherwise."""

import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest

from conftest import CLI

ROOT = Path(__file__).resolve().parents[1]
SIM_IP = "10.213.0.1"


def _ip(*args: str, ns: str | None = None) -> subprocess.CompletedProcess:
    cmd = ["ip", "netns", "exec", ns, "ip", *args] if ns else ["ip", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=30)


@pytest.fixture
def hosts():
    """{'sim', 'r0', 'r1', 'r2'} -> (namespace, address) on one bridge in its own namespace."""
    if os.geteuid() != 0:
        pytest.skip("network namespaces need root")
    if shutil.which("ip") is None:
        pytest.skip("iproute2 (ip) is not installed")
    tag = f"fg{os.getpid() % 100000}"
    bridge_ns = f"{tag}br"
    names = {"sim": 1, "r0": 2, "r1": 3, "r2": 4}
    created = []
    try:
        res = _ip("netns", "add", bridge_ns)
        if res.returncode != 0:
            pytest.skip(f"cannot create network namespaces here: {res.stderr.strip()}")
        created.append(bridge_ns)
        for cmd in (("link", "add", "br0", "type", "bridge"), ("link", "set", "br0", "up"),
                    ("link", "set", "lo", "up")):
            assert _ip(*cmd, ns=bridge_ns).returncode == 0
        out = {}
        for name, k in names.items():
            ns = f"{tag}{name}"
            assert _ip("netns", "add", ns).returncode == 0
            created.append(ns)
            a, b = f"{tag}{k}a", f"{tag}{k}b"
            steps = [
                (("link", "add", a, "type", "veth", "peer", "name", b), None),
                (("link", "set", a, "netns", ns), None),
                (("link", "set", b, "netns", bridge_ns), None),
                (("link", "set", b, "master", "br0"), bridge_ns),
                (("link", "set", b, "up"), bridge_ns),
                (("addr", "add", f"10.213.0.{k}/24", "dev", a), ns),
                (("link", "set", a, "up"), ns),
                (("link", "set", "lo", "up"), ns),
            ]
            for cmd, where in steps:
                res = _ip(*cmd, ns=where)
                if res.returncode != 0:
                    pytest.skip(f"cannot set up veth links here: ip {' '.join(cmd)}: {res.stderr.strip()}")
            out[name] = (ns, f"10.213.0.{k}")
        ping = subprocess.run(["ip", "netns", "exec", out["r2"][0], "ping", "-c", "1", "-W", "2", SIM_IP],
                              capture_output=True, text=True, timeout=30) if shutil.which("ping") else None
        if ping is not None and ping.returncode != 0:
            pytest.skip(f"the bridged namespaces cannot reach each other: {ping.stdout.strip()[-200:]}")
        yield out
    finally:
        for ns in reversed(created):
            _ip("netns", "delete", ns)


def test_chain_across_network_namespaces(hosts):
    run = f"netns{os.getpid()}"
    common = ["--run", run, "--lockstep", "--insecure", "--set", "camera.width_px=160", "--set", "camera.height_px=120",
              "--set", "link.drop_prob=0.1", "--set", "link.latency_ms=50"]
    py = [*CLI]
    hub = f"tcp/{SIM_IP}:7447"
    cmds = {"sim": ["sim", "--robots", "3", "--duration", "3", "--listen", hub, *common]}
    for k in range(3):
        cmds[f"r{k}"] = ["agent", "--id", str(k), "--estimator", "oracle",
                         "--connect", hub, *common]
    procs = {n: subprocess.Popen(["ip", "netns", "exec", hosts[n][0], *py, *argv], cwd=ROOT, text=True,
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE) for n, argv in cmds.items()}
    try:
        outs = {n: p.communicate(timeout=240) for n, p in procs.items()}
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
    for n, p in procs.items():
        assert p.returncode == 0, (n, outs[n][1][-1500:])
    res = {n: json.loads(outs[n][0].strip().splitlines()[-1]) for n in procs}
    assert res["sim"]["ticks"] == 90 and res["sim"]["lockstep_timeouts"] == 0
    for k in range(3):
        assert res[f"r{k}"]["steps"] >= 85
    for k in (1, 2):  # leader state crossed hosts (robot k-1's -> the sim's -> robot k's) through the impaired link
        r = res[f"r{k}"]
        assert r["link_sent"] >= 85 and r["link_dropped"] > 0 and r["link_delivered"] > 0.7 * r["link_sent"]
        assert r["processed"] >= 85 and r["late_truth"] == 0
