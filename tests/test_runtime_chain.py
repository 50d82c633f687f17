"""A 3-robot chain as real processes over Zenoh (lockstep), with 20% drop and 50 ms latency on the
leader-to-follower state links: the CBF keeps 0 FOV violation steps, the baseline violates in stage 2."""

import json
import subprocess
from pathlib import Path

import numpy as np

from conftest import CLI
from fovguard.common.recording import verify

SHORT = """
[[scenario.stages]]
duration_s = 4.0
L_d_m = 1.5
alpha_d_rad = 0.0
[[scenario.stages]]
duration_s = 8.0
L_d_m = 1.5
alpha_d_rad = 1.0
[[scenario.stages]]
duration_s = 3.0
L_d_m = 1.5
alpha_d_rad = 0.0
"""


def launch_cmd(out: Path, cfg: Path, controller: str, duration: float, *extra: str) -> list[str]:
    return [*CLI, "launch", "--robots", "3", "--env", "oval", "--controller", controller,
            "--estimator", "oracle", "--duration", str(duration), "--lockstep", "--config", str(cfg),
            "--out", str(out), *extra]


def test_lossy_chain_cbf_holds_the_fov_and_the_baseline_loses_it_in_stage_2(tmp_path):
    cfg = tmp_path / "short.toml"
    cfg.write_text(SHORT)
    runs = {c: tmp_path / c for c in ("cbf", "baseline")}
    procs = {c: subprocess.Popen(launch_cmd(out, cfg, c, 15.0, "--drop", "0.2", "--latency-ms", "50"),
                                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
             for c, out in runs.items()}
    for c, p in procs.items():
        out, _ = p.communicate(timeout=600)
        assert p.returncode == 0, out[-2000:]
    m = {c: json.loads((out / "metrics.json").read_text()) for c, out in runs.items()}
    for c in runs:
        assert m[c]["completed"] and m[c]["clock"] == "lockstep"
        links = m[c]["links"]
        # Two state links, ~450 states each: 20% of them dropped (binomial, 4 sigma), all counted.
        assert links["sent"] > 800 and 0.13 * links["sent"] < links["dropped"] < 0.27 * links["sent"]
        assert links["delivered"] <= links["sent"] - links["dropped"]
        assert links["rejected_payloads"] == 0
        assert m[c]["link_config"] == {"drop_prob": 0.2, "latency_ms": 50.0, "jitter_ms": 0.0}
        assert (runs[c] / "pairs.png").stat().st_size > 10_000 and (runs[c] / "run.rrd").stat().st_size > 10_000
        assert verify(runs[c] / "run.rrd")  # one merged recording that Rerun loads
    assert [p["fov_violation_steps"] for p in m["cbf"]["pairs"]] == [0, 0]
    assert any(p["stages"][0]["fov_violation_steps"] == 0 and p["stages"][1]["fov_violation_steps"] > 0
               for p in m["baseline"]["pairs"])
    assert m["cbf"]["pairs"][0]["filter_active_fraction"] > 0  # the filter did the work
    # Lockstep is deterministic: the same seeds drop the same states in both runs.
    assert m["cbf"]["links"]["dropped"] == m["baseline"]["links"]["dropped"]


def _errors(stderr: str) -> list[str]:
    """Our error lines (pybullet prints its build time on import, which is not ours)."""
    return [ln for ln in stderr.splitlines() if ln.startswith("fovguard")]


def test_launch_rejects_bad_input_with_one_line(tmp_path):
    res = subprocess.run([*CLI, "launch", "--robots", "1", "--estimator", "oracle",
                          "--duration", "1", "--out", str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and len(_errors(res.stderr)) == 1 and "--robots" in res.stderr
    res = subprocess.run([*CLI, "launch", "--estimator", "oracle", "--duration", "1",
                          "--set", "link.drop_prob=2", "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "drop_prob" in res.stderr and len(_errors(res.stderr)) == 1


def test_lockstep_runs_repeat_exactly(tmp_path):
    """Two lockstep runs of one configuration give the same record, step for step: a follower steps
    on a frame only with the odometry of its tick and its leader's state of the tick before, however
    late either arrives (both runs at once, so that they compete for the CPU)."""
    from conftest import SHORT as MISSION

    cfg = tmp_path / "short.toml"
    cfg.write_text(MISSION)
    runs = [tmp_path / f"run{k}" for k in (0, 1)]
    procs = [subprocess.Popen(launch_cmd(out, cfg, "cbf", 8.0, "--drop", "0.2"), stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True) for out in runs]
    for p in procs:
        out, _ = p.communicate(timeout=600)
        assert p.returncode == 0, out[-2000:]
    a, b = (np.load(out / "record.npz") for out in runs)
    for key in ("t", "poses", "est", "u_nominal", "h", "active", "modified"):
        assert np.array_equal(a[key], b[key], equal_nan=True), key
