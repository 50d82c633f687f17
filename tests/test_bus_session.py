"""Zenoh sessions from config over real loopback sessions: key table, typed pub/sub, rejected payloads."""

import json
import threading
import time

import pytest

from conftest import free_port, wait_until
from fovguard.common.bus import Bus, session_config
from fovguard.common.config import BusConfig, ConfigError
from fovguard.common.keys import Keys
from fovguard.common.messages import CmdVel, Odom, State


def test_key_table():
    k = Keys("r1")
    assert k.camera(2) == "fovguard/r1/robot/2/camera"
    assert k.odom(0) == "fovguard/r1/robot/0/odom"
    assert k.cmd_vel(1) == "fovguard/r1/robot/1/cmd_vel"
    assert k.state(1) == "fovguard/r1/robot/1/state"
    assert k.truth() == "fovguard/r1/truth" and k.clock() == "fovguard/r1/clock"


def test_default_endpoints_are_explicit_loopback_and_multicast_is_off():
    cfg = BusConfig(hub="tcp/127.0.0.1:7999")
    hub, node = session_config(cfg, "hub"), session_config(cfg, "node")
    get = lambda c, key: json.loads(c.get_json(key))  # noqa: E731
    assert get(hub, "listen/endpoints") == ["tcp/127.0.0.1:7999"] and get(hub, "mode") == "router"
    # A node is a client of the hub: one link, nothing to reconnect to but the hub (common/bus.py).
    assert get(node, "connect/endpoints") == ["tcp/127.0.0.1:7999"] and get(node, "mode") == "client"
    assert get(node, "listen/endpoints") == []
    assert get(node, "scouting/multicast/enabled") is False
    assert get(node, "transport/link/tx/lease") == 1000
    client = session_config(BusConfig(mode="client", connect=("tcp/10.0.0.1:7447",)), "node")
    assert get(client, "mode") == "client" and get(client, "listen/endpoints") == []


def test_typed_pub_sub_between_peers_through_the_hub_and_rejected_payloads_counted():
    cfg = BusConfig(hub=f"tcp/127.0.0.1:{free_port()}", run="sess")
    with Bus(cfg, "hub", "sim") as hub, Bus(cfg, "node", "robot/0") as a, Bus(cfg, "node", "robot/1") as b:
        got, lock = [], threading.Lock()

        def on_state(m):
            with lock:
                got.append(m)

        b.subscribe(b.keys.state(0), State, on_state)
        for bus in (hub, a, b):
            bus.announce()
        assert wait_until(lambda: {"sim", "robot/0", "robot/1"} <= hub.alive())
        msg = State(robot=0, seq=1, stamp=0.5, v=0.3, omega=0.1, theta=1.2, inc=1)
        assert wait_until(lambda: (a.publish(a.keys.state(0), msg), got)[1], timeout=5.0)  # peers reach each other
        a.put_raw(a.keys.state(0), b"\x00garbage")
        a.put_raw(a.keys.state(0), msg.encode()[:-4])
        # valid message of the wrong kind
        a.publish(a.keys.state(0), Odom(robot=0, seq=1, stamp=0.5, x=0, y=0, theta=0, v=0, omega=0))
        assert wait_until(lambda: b.rejected_total() == 3)
        with lock:
            assert all(m == msg for m in got)
        assert b.rejected[b.keys.state(0)] == 3


def test_a_handler_exception_is_counted_not_raised():
    cfg = BusConfig(hub=f"tcp/127.0.0.1:{free_port()}", run="errs")
    with Bus(cfg, "hub", "sim") as hub, Bus(cfg, "node", "robot/1") as node:
        def boom(m):
            raise RuntimeError("handler bug")

        node.subscribe(node.keys.cmd_vel(1), CmdVel, boom)
        time.sleep(0.3)
        for k in range(3):
            hub.publish(node.keys.cmd_vel(1), CmdVel(robot=1, seq=k, stamp=0.0, v=0.0, omega=0.0))
        assert wait_until(lambda: node.handler_errors == 3)


def test_client_without_router_fails_with_one_line_config_error():
    cfg = BusConfig(mode="client", connect=(f"tcp/127.0.0.1:{free_port()}",))
    with pytest.raises(ConfigError) as err:
        Bus(cfg, "node", "robot/1", timeout_s=0.6)
    assert "\n" not in str(err.value)
