"""The executor on a local Ray instance on loopback (2 CPUs): the same small falsification campaign gives the same
summary.json and trials.json as on local processes, and a Ray worker killed mid-campaign loses no trial and
counts none twice; a calibration made on Ray is the local one to the byte. Skipped without the cluster extra."""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path

import pytest

from conftest import calibration_doc

ray = pytest.importorskip("ray", reason="the cluster extra is not installed: pip install -e '.[cluster]'")
pytest.importorskip("optuna", reason="the cluster extra is not installed: pip install -e '.[cluster]'")

from fovguard.deploy.experiments.executor import LocalExecutor, RayExecutor  # noqa: E402
from fovguard.deploy.experiments.falsify.campaign import Campaign, run_campaign  # noqa: E402
from fovguard.deploy.experiments.falsify.space import Space  # noqa: E402

# Two short stages (2 s behind, 3 s beside), three parameters; 2 strategies x 2 controllers x budget 4 = 16 trials.
SPACE = {
    "search": {"batch": 2, "keep": 1},
    "base": {"run": {"robots": 3}, "scenario": {"stages": [{"duration_s": 2.0, "L_d_m": 1.5, "alpha_d_rad": 0.0},
                                                          {"duration_s": 3.0, "L_d_m": 1.5, "alpha_d_rad": 1.0}]}},
    "param": [{"key": "scenario.stages.1.alpha_d_rad", "range": [-1.3, 1.3]},
              {"key": "link.drop_prob", "range": [0.0, 0.6]},
              {"key": "margin", "choices": ["fixed", "conformal"]}],
}


@pytest.fixture(scope="module")
def cluster():
    """A Ray instance of this test process on loopback, stopped afterwards (under load its agents start slowly:
    the raylet's default 15 s wait for them failed here once)."""
    os.environ.setdefault("RAY_agent_register_timeout_ms", "120000")
    os.environ.setdefault("RAY_raylet_start_wait_time_s", "120")
    ray.init(num_cpus=2, include_dashboard=False, _node_ip_address="127.0.0.1", log_to_driver=False)
    yield
    ray.shutdown()


def campaign(tmp_path: Path, space: dict = SPACE, budget: int = 4) -> Campaign:
    cal = tmp_path / "cal.json"
    cal.write_text(json.dumps(calibration_doc(3)))
    return Campaign(Space.model_validate(space), "", "test space", budget, "kinematic", str(cal), None)


def outputs(out: Path) -> tuple[str, str]:
    return (out / "summary.json").read_text(), (out / "trials.json").read_text()


def ray_workers_busy() -> list[int]:
    """PIDs of this process's descendants that are Ray workers running a task (their title is ray::<function>)."""
    children: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(d.name))
    mine, todo = [], [os.getpid()]
    while todo:
        for c in children.get(todo.pop(), []):
            mine.append(c)
            todo.append(c)
    busy = []
    for pid in mine:
        try:
            title = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[0].decode(errors="replace")
        except OSError:
            continue
        if title.startswith("ray::_call_ray"):
            busy.append(pid)
    return busy


def test_the_same_campaign_on_local_processes_and_on_ray_gives_identical_summaries(tmp_path, cluster):
    c = campaign(tmp_path)
    run_campaign(c, LocalExecutor(2), tmp_path / "local")
    ex = RayExecutor()
    assert "ray, 1 node, 2 CPUs" == ex.name
    run_campaign(c, ex, tmp_path / "ray")
    local, on_ray = outputs(tmp_path / "local"), outputs(tmp_path / "ray")
    assert local == on_ray
    trials = json.loads(local[1])
    assert len(trials) == 16 and len({t["name"] for t in trials}) == 16
    assert any(t["rho_m"] < 0 for t in trials if t["controller"] == "baseline")  # a 1 rad side stage: seen leaving


def test_a_ray_worker_killed_mid_campaign_loses_no_trial_and_counts_none_twice(tmp_path, cluster):
    space = {**SPACE, "search": {"batch": 4, "keep": 1}}
    c = campaign(tmp_path, space)
    run_campaign(c, LocalExecutor(1), tmp_path / "local")
    killed: list[int] = []

    def kill_one() -> None:
        end = time.monotonic() + 120.0
        while time.monotonic() < end and not killed:
            busy = ray_workers_busy()
            if busy:
                os.kill(busy[0], signal.SIGKILL)
                killed.append(busy[0])
            time.sleep(0.05)

    killer = threading.Thread(target=kill_one, daemon=True)
    killer.start()
    run_campaign(c, RayExecutor(), tmp_path / "ray")
    killer.join()
    assert killed, "no Ray worker was seen running a trial"
    print(f"killed Ray worker {killed[0]} while it ran a trial")
    assert outputs(tmp_path / "local") == outputs(tmp_path / "ray")
    trials = json.loads((tmp_path / "ray" / "trials.json").read_text())
    assert sorted(t["name"] for t in trials) == sorted({t["name"] for t in trials}) and len(trials) == 16


def test_a_calibration_on_ray_is_the_local_one_bit_for_bit(tmp_path, cluster, model):
    """The model file reaches the Ray workers as bytes (no shared file system needed); the file written is the
    same to the byte."""
    from fovguard.common.config import FovguardConfig
    from fovguard.deploy.experiments.calibrate import calibrate

    cfg = FovguardConfig()
    files = []
    for ex in (LocalExecutor(2), RayExecutor()):
        cal = calibrate(model, ["oval"], 2, 1000, 30, 0.2, 4, cfg, progress=False, executor=ex)
        files.append(cal.model_dump_json(indent=1))
    assert files[0] == files[1]
    assert sum(d.scores for d in json_tables(files[0])) > 0


def json_tables(text: str) -> list:
    from fovguard.common.calibration import SCENES, Calibration

    cal = Calibration.model_validate_json(text)
    return [d for s in SCENES for d in cal.table(s).data]

