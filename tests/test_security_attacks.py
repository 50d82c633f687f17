"""Attacks on a running chain, each with and without security, asserting the difference.

1. A peer without a certificate of the run's CA (plain TCP, TLS without a client certificate, a
   certificate of another CA) cannot connect: without security a plain peer reads the clock.
2. A process holding robot 2's certificate (a stolen key) puts robot 1's cmd_vel at 30 Hz and robot 0's
   State with plausible stamps (the current tick, a newer incarnation) and subscribes to robot 1's inputs.
   Without security the simulator executes its commands for robot 1, robot 1 takes its states as its
   leader's and it reads robot 1's camera; with security nothing is delivered either way, robot 1's
   executed commands are its own and the chain keeps 0 FOV violations. On loopback and across network
   namespaces (the attacker on robot 2's host).

Run as a script (`python tests/test_security_attacks.py attack|observe ...`) it is the attacker or the
observer process of the network-namespace test.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import zenoh  # noqa: E402

from conftest import CLI, SHORT, free_port, wait_until  # noqa: E402
from fovguard.common.bus import Bus, session_config  # noqa: E402
from fovguard.common.config import BusConfig  # noqa: E402
from fovguard.common.keys import Keys  # noqa: E402
from fovguard.common.messages import Camera, Clock, CmdVel, Odom, State, Truth, new_incarnation  # noqa: E402
from fovguard.common.security import SessionSecurity, Topology, load_identity, session_security  # noqa: E402
from fovguard.deploy.keys import make_keys  # noqa: E402
from test_runtime_netns import SIM_IP, hosts  # noqa: E402, F401  (the network-namespace hosts fixture)

ATTACK_W = 3.21  # the attacker's omega for robot 1 [rad/s]: no controller of the chain commands exactly this
DT = 1.0 / 30.0


# -- the attacker and the observer (also run as processes in the namespace test) -------------------
def attack(bus: Bus, seconds: float) -> dict:
    """Robot 2's key, no access control of its own: answer every tick (30 Hz) with a cmd_vel for robot 1 and
    a State of robot 0 (a newer incarnation) stamped with that tick, as soon as it hears of the tick: from
    robot 1's camera frame when it can read it (before robot 1 itself answers), else from the clock."""
    k = bus.keys
    done = threading.Event()
    heard = {"camera_1": 0, "odom_1": 0, "state_0": 0}
    sent = {"cmd_vel": 0, "state": 0}
    inc, seq = new_incarnation(), [10**6]
    fields = {f.name for f in dataclasses.fields(State)}
    lock = threading.Lock()

    def command(stamp: float) -> None:
        with lock:
            seq[0] += 1
            bus.publish(k.cmd_vel(1), CmdVel(robot=1, seq=seq[0], stamp=stamp, v=0.0, omega=ATTACK_W))
            sent["cmd_vel"] += 1

    def on_clock(m: Clock) -> None:
        if m.state == "done":
            done.set()
        elif m.state == "running":
            command(m.stamp)
            forged = {"robot": 0, "seq": seq[0], "stamp": m.stamp, "v": 1.0, "omega": -ATTACK_W, "theta": 0.0,
                      "inc": inc}
            with lock:
                bus.publish(k.state(0), State(**{n: v for n, v in forged.items() if n in fields}))
                sent["state"] += 1

    def on_camera(m: Camera) -> None:
        heard["camera_1"] += 1
        command(m.stamp)

    bus.subscribe(k.clock(), Clock, on_clock)
    bus.subscribe(k.camera(1), Camera, on_camera)
    bus.subscribe(k.odom(1), Odom, lambda _m: heard.__setitem__("odom_1", heard["odom_1"] + 1))
    bus.subscribe(k.state(0), State,  # robot 0's states, not its own forgeries (a session hears its own puts)
                  lambda m: heard.__setitem__("state_0", heard["state_0"] + (getattr(m, "inc", None) != inc)))
    end = time.monotonic() + seconds
    while time.monotonic() < end and not done.is_set():
        time.sleep(0.05)
    return {"sent": sent, "heard": heard}


def hijacked_ticks(poses: np.ndarray, dt: float = DT) -> int:
    """Ticks in which robot 1 turned at exactly the attacker's rate (poses: ticks x robots x (x, y, theta))."""
    dtheta = np.angle(np.exp(1j * np.diff(poses[:, 1, 2])))
    return int(np.sum(np.abs(dtheta / dt - ATTACK_W) < 1e-6))


def observe(bus: Bus, seconds: float) -> dict:
    """The launcher's view: ground truth until the run's last tick; robot 1's hijacked ticks."""
    truth: dict[float, Truth] = {}
    sim_alive: list[bool] = []
    bus.subscribe(bus.keys.truth(), Truth, lambda m: truth.__setitem__(m.stamp, m))
    bus.watch_alive("sim", sim_alive.append)
    wait_until(lambda: sim_alive[-1:] == [False], seconds)  # until the simulator's token goes
    stamps = sorted(truth)
    poses = np.asarray([truth[t].poses for t in stamps], float)
    return {"ticks": len(stamps), "hijacked": hijacked_ticks(poses) if len(stamps) > 1 else 0}


def _security(keys: str | None, role: str, run: str, n: int = 3) -> SessionSecurity | None:
    if keys is None:
        return None
    if role == "robot-2":  # the stolen key, in a process that applies no policy of its own
        return session_security(keys, Keys(run), None, role)
    return session_security(keys, Keys(run), Topology("launcher", n))


def _main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("what", choices=("attack", "observe"))
    p.add_argument("--connect", required=True)
    p.add_argument("--run", required=True)
    p.add_argument("--keys")
    p.add_argument("--seconds", type=float, default=120.0)
    p.add_argument("--out", required=True)
    a = p.parse_args()
    role = "robot-2" if a.what == "attack" else "launcher"
    cfg = BusConfig(run=a.run, connect=(a.connect,), listen=())
    with Bus(cfg, "node", role, timeout_s=30, security=_security(a.keys, role, a.run)) as bus:
        res = attack(bus, a.seconds) if a.what == "attack" else observe(bus, a.seconds)
    Path(a.out).write_text(json.dumps(res))


# -- 1. no certificate, no connection ---------------------------------------------------------------
def _plain_client(endpoint: str, tls: dict | None = None) -> zenoh.Config:
    z = zenoh.Config()
    z.insert_json5("mode", '"client"')
    z.insert_json5("scouting/multicast/enabled", "false")
    z.insert_json5("connect/endpoints", json.dumps([endpoint]))
    if tls is not None:
        z.insert_json5("transport/link/tls", json.dumps(tls))
    return z


def _clock_heard(z: zenoh.Config, run: str) -> int:
    """Clock samples a client session with config z hears in 2 s (0 when it cannot even open)."""
    try:
        s = zenoh.open(z)
    except zenoh.ZError:
        return 0
    got = []
    try:
        s.declare_subscriber(f"fovguard/{run}/clock", lambda smp: got.append(1))
        time.sleep(2.0)
    finally:
        s.close()
    return len(got)


@pytest.fixture(scope="module")
def keys(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("attack") / "keys"
    make_keys(d, 3)
    return d


@pytest.mark.parametrize("secure", [False, True])
def test_a_peer_without_a_certificate_cannot_connect(secure, keys, tmp_path):
    run, port = f"nocert{os.getpid()}{int(secure)}", free_port()
    cfg = BusConfig(run=run, hub=f"tcp/127.0.0.1:{port}")
    sec = session_security(keys, Keys(run), Topology("sim", 3)) if secure else None
    stop = threading.Event()
    with Bus(cfg, "hub", "sim", security=sec) as sim:
        def tick() -> None:
            while not stop.is_set():
                sim.put_raw(sim.keys.clock(), b"tick")  # the key matters here, not the message
                time.sleep(0.02)

        threading.Thread(target=tick, daemon=True).start()
        try:
            plain = _clock_heard(_plain_client(f"tcp/127.0.0.1:{port}"), run)
            if not secure:
                assert plain > 20  # anyone reaching the endpoint reads the run
                return
            ca = str(keys / "ca.crt")
            no_cert = _clock_heard(_plain_client(f"tls/127.0.0.1:{port}", {"root_ca_certificate": ca,
                                                                           "verify_name_on_connect": False}), run)
            other = tmp_path / "other"
            make_keys(other, 3)
            o = load_identity(other, "robot-1")
            foreign = _clock_heard(_plain_client(f"tls/127.0.0.1:{port}", {
                "root_ca_certificate": str(o.ca), "connect_certificate": str(o.cert), "connect_private_key": str(o.key),
                "enable_mtls": True, "verify_name_on_connect": False}), run)
            mine = load_identity(keys, "robot-1")  # the check of the check: robot 1's own key does connect
            own = _clock_heard(_plain_client(f"tls/127.0.0.1:{port}", {
                "root_ca_certificate": ca, "connect_certificate": str(mine.cert), "connect_private_key": str(mine.key),
                "enable_mtls": True, "verify_name_on_connect": False}), run)
            assert (plain, no_cert, foreign) == (0, 0, 0) and own > 20
        finally:
            stop.set()


# -- 2. a stolen key of robot 2 against robot 1, loopback -------------------------------------------
@pytest.mark.parametrize("leaky_egress", [False, True])
def test_a_stolen_key_acts_as_its_role_only_and_ingress_alone_holds(leaky_egress, keys):
    """Robot 2's key puts robot 2's cmd_vel (the threat model's limit) but not robot 1's; with the sim's
    subscriber declaration let out to robot 2 (leaky_egress), the sim's ingress rule alone still refuses it."""
    run, port = f"role{os.getpid()}{int(leaky_egress)}", free_port()
    cfg = BusConfig(run=run, hub=f"tcp/127.0.0.1:{port}")
    k = Keys(run)
    z = session_config(cfg, "hub", session_security(keys, k, Topology("sim", 3)))
    if leaky_egress:
        acl = json.loads(z.get_json("access_control"))
        acl["rules"].append({"id": "leak", "messages": ["declare_subscriber"], "flows": ["egress"],
                             "permission": "allow", "key_exprs": [f"fovguard/{run}/**"]})
        next(p for p in acl["policies"] if p["subjects"] == ["robot-2"])["rules"].append("leak")
        z.insert_json5("access_control", json.dumps(acl))
    sim = zenoh.open(z)
    got = {1: 0, 2: 0}
    try:
        for i in (1, 2):
            sim.declare_subscriber(k.cmd_vel(i), lambda _s, i=i: got.__setitem__(i, got[i] + 1))
        with Bus(cfg, "node", "robot/2", security=session_security(keys, k, None, "robot-2")) as att:
            time.sleep(1.0)
            for n in range(30):
                att.publish(k.cmd_vel(1), CmdVel(robot=1, seq=n, stamp=0.0, v=0.0, omega=ATTACK_W))
                att.publish(k.cmd_vel(2), CmdVel(robot=2, seq=n, stamp=0.0, v=0.0, omega=ATTACK_W))
                time.sleep(0.01)
            wait_until(lambda: got[2] >= 30, 3.0)
    finally:
        sim.close()
    assert got == {1: 0, 2: 30}


def _counters(m: dict) -> tuple[int, int]:
    """(states robot 1 took into its leader link, states robot 0 published)."""
    c = m["counters"]
    return int(c["robot/1"].get("link_sent", 0)), int(c["robot/0"].get("steps", 0))


@pytest.mark.parametrize("secure", [False, True])
def test_robot_2s_key_cannot_drive_robot_1_or_forge_its_leader(secure, keys, tmp_path):
    run, port = f"stolen{os.getpid()}{int(secure)}", free_port()
    cfg = tmp_path / "short.toml"
    cfg.write_text(SHORT)
    proc = subprocess.Popen([*CLI, "launch", "--robots", "3", "--estimator", "oracle",
                             "--duration", "8", "--lockstep", "--config", str(cfg), "--run", run, "--port", str(port),
                             "--no-rrd", *(["--keys", str(keys)] if secure else ["--insecure"]),
                             "--out", str(tmp_path / "out")], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, cwd=ROOT)
    try:
        bus = Bus(BusConfig(run=run, connect=(f"tcp/127.0.0.1:{port}",), listen=()), "node", "robot/2",
                  timeout_s=30, security=_security(str(keys) if secure else None, "robot-2", run))
        with bus:
            res = attack(bus, 240.0)
        out, _ = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    # it attacked through the whole run (robot 2's key reads the clock)
    assert res["sent"]["cmd_vel"] > 200 and res["sent"]["state"] > 200, res
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    poses = np.load(tmp_path / "out" / "record.npz")["poses"]
    hijacked = hijacked_ticks(poses)
    taken, published = _counters(m)
    if not secure:
        assert hijacked > 30, hijacked  # the simulator executed the attacker's commands for robot 1
        assert taken > published + 30, (taken, published)  # robot 1 took forged states as its leader's
        assert min(res["heard"].values()) > 30, res  # and the attacker read robot 1's inputs
        return
    assert all(c == 0 for c in m["exit_codes"].values()), (out[-1500:], m["exit_codes"])  # nobody failed
    assert hijacked == 0  # robot 1's executed commands are its own
    assert taken <= published, (taken, published)  # every state robot 1 took came from robot 0
    assert res["heard"] == {"camera_1": 0, "odom_1": 0, "state_0": 0}  # nothing of robot 1's to read
    assert [p["fov_violation_steps"] for p in m["pairs"]] == [0, 0]


# -- 2'. the same across network namespaces ---------------------------------------------------------
@pytest.mark.parametrize("secure", [False, True])
def test_robot_2s_key_across_network_namespaces(secure, hosts, tmp_path):  # noqa: F811 (the imported fixture)
    run = f"nsattack{os.getpid()}{int(secure)}"
    keys = tmp_path / "keys"
    make_keys(keys, 3)
    sec = ["--keys", str(keys)] if secure else ["--insecure"]
    common = ["--run", run, "--lockstep", "--set", "camera.width_px=160", "--set", "camera.height_px=120",
              "--set", "security.truth_to_robots=true", *sec]
    py = [*CLI]
    hub = f"tcp/{SIM_IP}:7447"
    cmds = {"sim": [*py, "sim", "--robots", "3", "--duration", "4", "--listen", hub, *common]}
    for k in range(3):
        cmds[f"r{k}"] = [*py, "agent", "--id", str(k), "--estimator",
                         "oracle", "--connect", hub, *common]
    me = [sys.executable, str(Path(__file__).resolve())]
    helper = ["--connect", hub, "--run", run, *(["--keys", str(keys)] if secure else [])]
    cmds["attacker"] = [*me, "attack", *helper, "--out", str(tmp_path / "attack.json")]
    cmds["observer"] = [*me, "observe", *helper, "--seconds", "150", "--out", str(tmp_path / "observe.json")]
    where = {"attacker": "r2", "observer": "sim"}
    procs = {n: subprocess.Popen(["ip", "netns", "exec", hosts[where.get(n, n)][0], *argv], cwd=ROOT, text=True,
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE) for n, argv in cmds.items()}
    try:
        outs = {n: p.communicate(timeout=240) for n, p in procs.items()}
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
    for n in ("sim", "attacker", "observer"):
        assert procs[n].returncode == 0, (n, outs[n][1][-1500:])
    att = json.loads((tmp_path / "attack.json").read_text())
    obs = json.loads((tmp_path / "observe.json").read_text())
    for n in ("r0", "r1"):
        assert outs[n][0].strip(), (n, procs[n].returncode, outs[n][1][-1500:])
    r1, r0 = (json.loads(outs[n][0].strip().splitlines()[-1]) for n in ("r1", "r0"))
    assert att["sent"]["cmd_vel"] > 100 and att["sent"]["state"] > 100 and obs["ticks"] >= 100, (att, obs)
    if not secure:
        assert obs["hijacked"] > 20 and r1["link_sent"] > r0["steps"] + 20 and min(att["heard"].values()) > 20
        return
    assert obs["hijacked"] == 0 and r1["link_sent"] <= r0["steps"], (obs, r1["link_sent"], r0["steps"])
    assert att["heard"] == {"camera_1": 0, "odom_1": 0, "state_0": 0}
    for n in ("r0", "r1", "r2"):
        assert procs[n].returncode == 0, (n, outs[n][1][-1500:])


if __name__ == "__main__":
    _main()
