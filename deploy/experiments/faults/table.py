"""The fault campaign's outputs a person reads: the Markdown table and the picture."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from fovguard.deploy.experiments.text import number


def faults_table(results: list[dict]) -> str:
    """Markdown table of the campaign (see the module docstring for what each column measures)."""
    rows = ["| fault | longest tick gap [ticks] | longest answer gap, robots not faulted [ticks] | faulted robot "
            "answers again after [s] | its follower tracks again after [s] | violation steps, pairs not faulted | "
            "faulted pairs: during / after | exit codes |", "|" + " --- |" * 8]
    for r in results:
        faulted = [p for p in r.get("pairs", []) if p["cut"]]
        during = sum(p["violations_during"] for p in faulted)
        after = sum(p["violations_after"] for p in faulted)
        codes = ", ".join(f"{n} {c}" for n, c in r["exit_codes"].items() if n != "observer")
        cells = [number(r.get(k), 2, missing="-") for k in ("sim_gap_ticks", "others_gap_ticks", "resume_s",
                                                            "follower_resume_s")]
        rows.append(f"| {r['fault']} | {' | '.join(cells)} | "
                    f"{r.get('uncut_violations', '-')} | "
                    f"{f'{during} / {after}' if faulted else '-'} | {codes} |")
    return "\n".join(rows) + "\n"


def plot_faults(results: list[dict], path: Path) -> None:
    """Two panels: the longest gaps of what the fault did not touch (against 2 ticks) and the time
    the faulted robot and its follower took to resume (against 1 s); a killed simulator has neither
    (the table says how its robots ended)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    results = [r for r in results if r["kind"] != "kill_sim"]
    names = [r["fault"] for r in results]
    y = np.arange(len(names))
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 0.45 * len(names) + 1.8), sharey=True)
    finite = lambda v: v if v is not None and math.isfinite(v) else np.nan  # noqa: E731
    a.barh(y - 0.2, [finite(r["sim_gap_ticks"]) for r in results], 0.4, label="simulator ticks", color="tab:blue")
    a.barh(y + 0.2, [finite(r["others_gap_ticks"]) for r in results], 0.4, label="answers of robots not faulted",
           color="tab:green")
    a.axvline(2.0, color="tab:red", ls="--", label="goal: 2 periods")
    a.set(xlabel="longest gap [ticks of 1/30 s]", yticks=y, yticklabels=names, title="what the fault did not touch")
    a.legend(loc="lower right", fontsize=8)
    b.barh(y - 0.2, [finite(r.get("resume_s")) for r in results], 0.4,
           label="faulted robot answers again (restart: with start-up)", color="tab:orange")
    b.barh(y + 0.2, [finite(r.get("follower_resume_s")) for r in results], 0.4,
           label="its follower tracks (restarts)", color="tab:purple")
    b.axvline(1.0, color="tab:red", ls="--", label="goal: 1 s")
    b.set(xlabel="time to resume after the fault ended [s]", title="the faulted robot")
    b.legend(loc="upper right", fontsize=8)
    a.invert_yaxis()
    fig.suptitle("Fault campaign: 3 robots in network namespaces, real time, oracle estimator")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
