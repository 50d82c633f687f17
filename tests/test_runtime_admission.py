"""What a robot and the simulator admit: plausible stamps, answers to published stamps, a
restarted leader's new incarnation, a 'done' only from the simulator's last tick; and a launch
whose robot cannot start fails fast with the robot's reason."""

import subprocess
import time
from pathlib import Path

import numpy as np

from conftest import CLI, SHORT, wait_until
from fovguard.agents.admission import LeaderGate, LockstepInputs, SimClock
from fovguard.common.messages import Camera, Clock, CmdVel, State
from test_runtime_faults import injected_chain

ROOT = Path(__file__).resolve().parents[1]


def test_sim_clock_rejects_stamps_from_the_future_and_other_simulators():
    c = SimClock(lead_s=1.0, max_rate=1.5, now=0.0)
    assert c.offer(7, 0.0, now=0.0) is None
    assert c.plausible(0.9, now=0.0) and not c.plausible(1.0e6, now=0.0)
    assert c.offer(7, 1.0e6, now=0.1) == "future_clock"
    assert c.offer(8, 0.1, now=0.1) == "foreign_clock"
    assert c.plausible(20.0, now=15.0)  # a 15 s silence (a cut): the simulator went on meanwhile
    assert c.offer(7, 10.0, now=10.0) is None
    # Clocks delayed by a stall arrive in a burst: an old one must not pull the bound below the present.
    assert c.offer(7, 5.0, now=13.0) is None
    assert c.plausible(13.5, now=13.0)


def test_leader_gate_takes_a_restarted_leader_at_once_and_drops_the_old_ones_leftovers():
    g = LeaderGate(silence_s=0.5)
    assert g.offer(inc=100, seq=1, t=0.0) and g.offer(100, 2, 0.1)
    assert not g.offer(100, 2, 0.2)  # a replay
    assert g.offer(200, 1, 0.3)  # restarted: its seq starts again
    assert not g.offer(100, 3, 0.4)  # the old incarnation's leftover
    assert g.offer(200, 2, 0.5)
    assert g.offer(50, 1, 1.2)  # a smaller incarnation (clock set back) once the current one is silent
    assert g.rejected == {"not_newer_state": 1, "old_incarnation": 1}


def test_lockstep_inputs_wait_for_the_ticks_odometry_and_the_leaders_state_of_the_tick_before():
    dt = 1 / 30
    g = LockstepInputs(dt, odom_every=1)
    assert not g.ready(0.0)  # no odometry yet
    g.odom(0.0)
    assert g.ready(0.0)  # tick 0: no leader state is due yet
    g.odom(dt)
    assert not g.ready(dt)  # tick 1 reads the leader's state of tick 0
    g.state(0.0)
    assert g.ready(dt) and not g.ready(2 * dt)  # tick 2: its own odometry is missing
    g.odom(2 * dt)
    assert not g.ready(2 * dt)  # ... and the leader's state of tick 1
    g.gave_up()  # the wait timed out: a late (or dead) leader is not waited for again
    assert g.ready(2 * dt)
    g.state(dt)  # its next state: waited for again from now on
    g.odom(3 * dt)
    assert not g.ready(3 * dt)
    g.state(2 * dt)
    assert g.ready(3 * dt)


def test_lockstep_inputs_at_a_slower_odometry_rate_read_the_last_odometry_tick():
    dt = 1 / 30
    g = LockstepInputs(dt, odom_every=3)  # odometry on ticks 0, 3, 6, ...
    g.odom(3 * dt)
    g.state(0.0)
    assert g.ready(3 * dt)  # tick 3: its odometry, the leader's answer to tick 0's
    assert not g.ready(4 * dt)  # ticks 4, 5: the leader's answer to tick 3's odometry (the last odometry tick < 4)
    g.state(3 * dt)
    assert g.ready(4 * dt) and g.ready(5 * dt)
    assert not g.ready(6 * dt)  # tick 6 needs tick 6's odometry
    g.odom(6 * dt)
    assert g.ready(6 * dt) and not g.ready(7 * dt)  # tick 7 reads the leader's answer to tick 6's odometry
    g.state(6 * dt)
    assert g.ready(7 * dt)


def test_forged_future_unasked_and_done_messages_are_dropped_and_counted(tmp_path):
    with injected_chain(tmp_path, "forger", 8.0) as (bus, m):
        clocks: list[Clock] = []
        bus.subscribe(bus.keys.clock(), Clock, lambda m: clocks.append(m) if m.state == "running" else None)
        assert wait_until(lambda: clocks and clocks[-1].stamp > 2.0, 120), "the chain never started"
        k = bus.keys
        frame = Camera.from_arrays(1, 10**6, 1.0e6, np.zeros((120, 160, 3), np.uint8), np.ones((120, 160), np.float32))
        for j in range(10):
            last = clocks[-1]
            # from the future: would spin robot 1
            bus.publish(k.cmd_vel(1), CmdVel(robot=1, seq=10**6, stamp=1.0e6, v=0.0, omega=7.0))
            # answers no frame
            bus.publish(k.cmd_vel(1), CmdVel(robot=1, seq=10**6, stamp=last.stamp - 0.0123, v=0.0, omega=7.0))
            bus.publish(k.camera(1), frame)
            bus.publish(k.state(0), State(robot=0, seq=10**6 + j, stamp=1.0e6, v=1.0, omega=7.0, theta=0.0,
                                          inc=last.inc + 1))
            # names the last tick
            bus.publish(k.clock(), Clock(seq=last.seq, stamp=last.stamp, state="done", clock="lockstep", inc=last.inc,
                                         end=last.stamp))
            time.sleep(0.1)
    c = m["counters"]
    assert m["completed"] and m["gaps"]["unanswered"] == 0, m["gaps"]
    # Each was sent 10 times; a stream drops rather than queues when a CPU is slow to send (common/bus.py).
    assert c["sim"]["rejected_future_cmd"] >= 5 and c["sim"]["rejected_unasked_cmd"] >= 5
    assert c["robot/1"]["rejected_future_frame"] >= 5 and c["robot/1"]["rejected_future_state"] >= 5
    assert all(c[f"robot/{i}"]["rejected_contradicted_done"] >= 5 for i in range(3))
    assert all(c[f"robot/{i}"]["steps"] >= c["sim"]["ticks"] for i in range(3))  # nobody left early
    assert [p["fov_violation_steps"] for p in m["pairs"]] == [0, 0]


def test_launch_with_a_robot_that_cannot_start_fails_fast_naming_its_log(tmp_path):
    cfg = tmp_path / "short.toml"
    cfg.write_text(SHORT)
    t0 = time.monotonic()
    r = subprocess.run([*CLI, "launch", "--robots", "3", "--estimator", "learned",
                        "--model", str(tmp_path / "missing.pt"), "--lockstep", "--config", str(cfg), "--no-rrd",
                        "--out", str(tmp_path / "out")], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert r.returncode == 1, r.stderr
    assert time.monotonic() - t0 < 60  # not the whole mission without its followers
    lines = r.stderr.strip().splitlines()
    assert lines and all(ln.startswith("fovguard launch: ") for ln in lines), r.stderr
    assert any("missing.pt" in ln
               and ("robot/1" in ln and "robot_1.log" in ln or "robot/2" in ln and "robot_2.log" in ln)
               for ln in lines), r.stderr


def test_replayed_states_and_oversize_payloads_are_refused_and_counted(tmp_path):
    """Message-level checks that TLS cannot give: a State replayed from earlier in the run (same
    incarnation, an old seq) and payloads past their message's MAX_BYTES (a 50 MB camera frame, a
    1 MB command), refused before decoding. With security nobody without a role's key gets this far
    (tests/test_security_attacks.py)."""
    with injected_chain(tmp_path, "replayer", 8.0, lossless=True) as (bus, m):  # blocks: a 50 MB put is not dropped
        states: list[State] = []
        clocks: list[Clock] = []
        bus.subscribe(bus.keys.state(0), State, states.append)
        bus.subscribe(bus.keys.clock(), Clock, lambda m: clocks.append(m) if m.state == "running" else None)
        assert wait_until(lambda: clocks and clocks[-1].stamp > 3.0, 120), "the chain never started"
        old = states[len(states) // 2]
        for _ in range(10):
            bus.publish(bus.keys.state(0), old)  # a valid state of the leader's incarnation, seen before
            time.sleep(0.05)
        bus.put_raw(bus.keys.camera(1), bytes(50 * 2**20))
        bus.put_raw(bus.keys.cmd_vel(1), bytes(2**20))
    c = m["counters"]
    assert c["robot/1"]["rejected_not_newer_state"] >= 5
    assert c["robot/1"]["rejected_oversize"] == 1 and c["sim"]["rejected_oversize"] == 1
    assert m["completed"] and [p["fov_violation_steps"] for p in m["pairs"]] == [0, 0]
