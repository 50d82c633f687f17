"""Regression scenarios: the cases a falsification campaign found and someone kept (tests/scenarios/<name>/, a
folder of DIR/cases copied as it is: config.toml, case.json, its calibration). Each is replayed and must give the
outcome it recorded: the robustness, the barrier, the follower and time where it was reached and the violation
steps. Kinematic cases replay in seconds; rendered ones (lockstep launches with the learned estimator) are slow
and need the model they were found with."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from fovguard.common.calibration import file_sha256

SCENARIOS = Path(__file__).parent / "scenarios"
CASES = sorted(p for p in SCENARIOS.iterdir() if (p / "case.json").is_file()) if SCENARIOS.is_dir() else []


def _param(case: Path):
    doc = json.loads((case / "case.json").read_text())
    marks = [pytest.mark.slow] if doc["fidelity"] == "rendered" else []
    return pytest.param(case, id=case.name, marks=marks)


def test_there_are_kept_scenarios():
    assert CASES, f"no kept scenarios in {SCENARIOS}"


@pytest.mark.parametrize("case", [_param(c) for c in CASES])
def test_a_kept_scenario_replays_its_recorded_outcome(case: Path):
    from fovguard.common.config import load_config
    from fovguard.deploy.experiments.falsify.campaign import replay

    doc = json.loads((case / "case.json").read_text())
    if doc["fidelity"] == "rendered":
        model = load_config(case / "config.toml").run.model
        if not Path(model).is_file() or file_sha256(model) != doc["model_sha256"]:
            pytest.skip(f"the model {model} this case was found with is not here")
    recorded, now = replay(case)
    assert now["rho_m"] == pytest.approx(recorded["rho_m"], rel=1e-6, abs=1e-9)
    assert {k: now[k] for k in recorded if k != "rho_m" and k != "t_s"} == \
           {k: recorded[k] for k in recorded if k != "rho_m" and k != "t_s"}
    assert now["t_s"] == pytest.approx(recorded["t_s"])
