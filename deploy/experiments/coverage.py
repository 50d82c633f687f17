"""Coverage of conformal calibrations on held-out rendered drives (`fovguard coverage`).

Test drives are rendered and scored exactly as calibration drives (deploy/calibrate.render_scores:
the same pair-state sweep, the same frames scored, in each scene of the chain), with seeds the
calibration never used (Calibration.check_disjoint), and judged against their scene's table. Each
score falls in the bin of its estimated (L~, |phi~|); a bin's
empirical coverage is the share of its scores at or below the bin's quantile, for |phi~ - phi|
against q_phi and for |L~ - L| against q_L, to be compared with 1 - alpha. A pooled bin is judged
against its pool's quantile, which guarantees the pool, not the bin; the table says which pool.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from fovguard.common.calibration import Calibration, Scene
from fovguard.deploy.experiments.calibrate import bin_names

BAND_POINTS = 2.0  # acceptance (oval): every bin with >= JUDGED_SCORES scores within this many points of 1 - alpha
JUDGED_SCORES = 200


def bin_coverage(cal: Calibration, scene: Scene, scores: dict[str, np.ndarray]) -> list[dict]:
    """One row per bin of cal's table for `scene` (range-major): its name, cell [range bin, |phi| bin], pool
    (group), test scores n, quantiles q_phi [rad] and q_L [m], and the shares cov_phi, cov_L [1] of the bin's
    scores within them (None when n = 0); scores are the scene's test drives'."""
    t = cal.table(scene)
    names = bin_names(cal.range_edges_m, cal.abs_phi_edges_rad)
    cells = [cal.cell(float(L), float(phi)) for L, phi in zip(scores["L"], scores["phi"])]
    flat = np.array([i * len(names[0]) + j for i, j in cells], dtype=np.int64)
    rows = []
    for i, row in enumerate(names):
        for j, name in enumerate(row):
            m = flat == i * len(row) + j
            q_phi, q_L = t.q_phi_rad[i][j], t.q_L_m[i][j]
            n = int(m.sum())
            rows.append({"bin": name, "cell": [i, j], "group": t.group[i][j], "n": n, "calibration_n": t.n[i][j],
                         "q_phi_rad": q_phi, "q_L_m": q_L,
                         "cov_phi": float(np.mean(scores["err_phi"][m] <= q_phi)) if n else None,
                         "cov_L": float(np.mean(scores["err_L"][m] <= q_L)) if n else None})
    return rows


def judge(rows: list[dict], alpha: float) -> dict:
    """Whether every bin with at least JUDGED_SCORES test scores covers within BAND_POINTS of 1 - alpha
    (both scores), the largest deviation [points] among those bins and how many were judged."""
    judged = [r for r in rows if r["n"] >= JUDGED_SCORES]
    dev = [100.0 * abs(r[k] - (1.0 - alpha)) for r in judged for k in ("cov_phi", "cov_L")]
    worst = max(dev, default=None)
    return {"judged_bins": len(judged), "worst_deviation_points": worst,
            "within_band": worst is not None and worst <= BAND_POINTS}


def coverage_lines(cal_name: str, env: str, scene: Scene, cal: Calibration, rows: list[dict]) -> list[str]:
    """A table of one (calibration, world, scene) for the terminal."""
    target = 100.0 * (1.0 - cal.alpha)
    out = [f"{env} test drives, scene {scene}, against {cal_name} (alpha {cal.alpha:g}, target {target:.1f} %): "
           "bin, pool, test n, coverage of q_phi and q_L [%]"]
    for r in rows:
        cov = ("-" if r["n"] == 0 else f"{100 * r['cov_phi']:5.1f}  {100 * r['cov_L']:5.1f}")
        out.append(f"  {r['bin']:34s} group {r['group']}  n {r['n']:6d}  {cov}")
    return out


def plot_coverage(panels: list[dict], path: Path) -> None:
    """One panel per (world, scene, calibration), (world, scene) in rows and calibrations side by side: each
    bin's coverage of q_phi and q_L (bars, test n under them), the 1 - alpha line and, for oval, the acceptance
    band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    covs = [r[k] for p in panels for r in p["bins"] for k in ("cov_phi", "cov_L") if r[k] is not None]
    bottom = max(0.0, min(0.8, math.floor(10 * (min(covs) - 0.05)) / 10)) if covs else 0.0
    envs = list(dict.fromkeys((p["env"], p["scene"]) for p in panels))
    cals = list(dict.fromkeys(p["calibration"] for p in panels))
    fig, axes = plt.subplots(len(envs), len(cals), figsize=(5.4 * len(cals), 3.9 * len(envs) + 0.6), sharey=True,
                             squeeze=False)
    for p in panels:
        ax = axes[envs.index((p["env"], p["scene"]))][cals.index(p["calibration"])]
        target = 1.0 - p["alpha"]
        x = np.arange(len(p["bins"]))
        for dx, key, label, colour in ((-0.2, "cov_phi", "bearing: |phi~ - phi| <= q_phi", "tab:blue"),
                                       (0.2, "cov_L", "range: |L~ - L| <= q_L", "tab:orange")):
            ax.bar(x + dx, [math.nan if r[key] is None else r[key] for r in p["bins"]], 0.4, color=colour,
                   label=label)
        if p["env"] == "oval":
            ax.axhspan(target - BAND_POINTS / 100, target + BAND_POINTS / 100, color="green", alpha=0.2,
                       label=f"acceptance band (oval, +-{BAND_POINTS:g} points)")
        ax.axhline(target, color="k", ls="--", lw=1.0, label="1 - alpha")
        for k, r in enumerate(p["bins"]):
            ax.text(k, bottom + 0.01, f"n {r['n']}" if r["n"] else "no scores", rotation=90, ha="center",
                    va="bottom", fontsize=7, color="0.2")
        ax.set_xticks(x, [r["bin"].split(",")[0][2:] + ("\ncentre" if r["cell"][1] == 0 else "\nedge")
                          for r in p["bins"]], fontsize=7)
        ax.set_ylim(bottom, 1.02)
        ax.set_title(f"{p['env']} test drives, scene {p['scene']}, calibration on {p['calibration_label']}",
                     fontsize=9)
        ax.grid(axis="y", alpha=0.3)
    for row in axes:
        row[0].set_ylabel("coverage per bin")
    handles, labels = axes[0][0].get_legend_handles_labels()
    ncol = min(len(labels), 2 * len(cals))
    fig.legend(handles, labels, loc="upper center", ncol=ncol, fontsize=8)
    fig.supxlabel("bin of the estimate: L~ [m], |phi~| in the centre or near the edge (the outermost two classes)",
                  fontsize=8)
    fig.tight_layout(rect=(0, 0, 1, 1 - (0.3 + 0.2 * math.ceil(len(labels) / ncol)) / fig.get_figheight()))
    fig.savefig(path, dpi=110)
    plt.close(fig)
