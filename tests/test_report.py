"""`fovguard report --quick` end to end: real launches, a model trained here, every output file.

The model is trained in the test from a small oval-track dataset (REPORT_IMAGES images,
REPORT_EPOCHS epochs): weaker than `make demo`'s, which is the point: the CBF must keep the
leader in view with it. About 5 minutes on 2 cores, so marked slow (`make test-all`): with it
`make test` took 15 min 8 s of pytest on a clean clone (2026-12-15), over its 15-minute budget.
"""

import json
import subprocess
from pathlib import Path

import pytest

from conftest import CLI

pytestmark = pytest.mark.slow

REPORT_IMAGES = 10000
REPORT_EPOCHS = 5
FIGURES = ("fig_oval2.png", "fig_outdoor2.png", "fig_oval3_pair2.png", "fig_filter.png",
           "fig_link_violations.png", "fig_link_error.png", "fig_chain_cost.png")


def _cli(*args: str, timeout: float) -> subprocess.CompletedProcess:
    r = subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, (r.stdout[-2000:], r.stderr[-2000:])
    return r


@pytest.fixture(scope="module")
def quick_report(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("report")
    _cli("dataset", "--env", "oval", "--n", str(REPORT_IMAGES), "--split", "train", "--seed", "11",
         "--out", str(root / "data"), timeout=600)
    _cli("train", "--data", str(root / "data"), "--out", str(root / "m.pt"), "--epochs", str(REPORT_EPOCHS),
         "--seed", "0", timeout=900)
    _cli("report", "--quick", "--out", str(root / "report"), "--model", str(root / "m.pt"), timeout=1500)
    return root / "report"


def test_quick_report_writes_every_figure_and_run(quick_report):
    md = (quick_report / "report.md").read_text()
    for fig in FIGURES:
        png = (quick_report / fig).read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000, fig
        assert f"({fig})" in md, f"{fig} not shown in report.md"
    assert "fovguard report --out" in md and "--quick" in md  # the command that regenerates it
    runs = sorted(p for p in (quick_report / "runs").iterdir() if p.is_dir())
    assert {p.name for p in runs} >= {"oval2-cbf", "oval2-baseline", "outdoor2-cbf", "outdoor2-baseline",
                                      "oval3-cbf", "oval3-baseline", "chain-4"}
    for run in runs:
        m = json.loads((run / "metrics.json").read_text())
        assert m["completed"], run.name
        assert (run / "run.rrd").stat().st_size > 10_000 and (run / "pairs.png").is_file(), run.name


def test_quick_report_cbf_keeps_the_leader_in_view(quick_report):
    s = json.loads((quick_report / "summary.json").read_text())
    assert s["quick"]
    assert s["cbf_violations"] == {"oval2": [0], "outdoor2": [0], "oval3": [0, 0]}
    assert all(v == 0 for row in s["link_violations"] for v in row)  # up to 30 % drop and 100 ms in --quick
    assert [(c["last_pair_violations"], c["all_pairs_violations"]) for c in s["chain"]] == [(0, 0), (0, 0)]
    # the baseline runs go through the same pipeline and do lose the leader (stage 2 conflicts with the FOV)
    assert sum(s["baseline_violations"]["oval2"]) > 0
