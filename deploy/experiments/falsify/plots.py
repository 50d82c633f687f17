"""The campaign's two figures: robustness over trials per strategy, and where failures cluster per parameter."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from fovguard.deploy.experiments.falsify.space import Space

COLOURS = {"uniform": "tab:blue", "tpe": "tab:orange", "cmaes": "tab:green"}
MARKERS = {"cbf": "o", "baseline": "^"}
FAILED = {"cbf": ("tab:red", 22, 1.0, 3), "baseline": ("sandybrown", 10, 0.5, 2)}  # colour, size, alpha, z order:
# the filter's failures drawn over the baseline's (which fail nearly everywhere)
SYMLOG_M = 0.2  # the failure panels' y axis is linear within +-0.2 m, logarithmic beyond: a filter's near misses
# and a baseline's metres-deep failures on one axis


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_robustness(trials: list[dict], controllers: tuple[str, ...], strategies: tuple[str, ...], path: Path) -> None:
    """One panel per controller: each trial's robustness (dots) and the lowest so far (line) per strategy, over
    the trial number; below the dashed zero line the leader left the view; y symlog."""
    plt = _plt()
    fig, axes = plt.subplots(1, len(controllers), figsize=(6.0 * len(controllers), 4.2), squeeze=False)
    for ax, ctl in zip(axes[0], controllers):
        for st in strategies:
            rs = sorted((t for t in trials if t["controller"] == ctl and t["strategy"] == st), key=lambda t: t["trial"])
            k = np.array([t["trial"] for t in rs])
            rho = np.array([math.nan if t.get("rho_m") is None else t["rho_m"] for t in rs])
            c = COLOURS.get(st, "k")
            ax.scatter(k, rho, s=12, color=c, alpha=0.45)
            low = np.fmin.accumulate(rho) if len(rho) else rho
            ax.step(k, low, where="post", color=c, lw=2.0, label=f"{st} (lowest {np.nanmin(rho):.3f} m)"
                    if np.isfinite(rho).any() else st)
        ax.axhline(0.0, color="k", ls="--", lw=1.0)
        ax.set_yscale("symlog", linthresh=SYMLOG_M)
        ax.set_title(f"{ctl}: robustness per trial", fontsize=10)
        ax.set_xlabel("trial")
        ax.set_ylabel("robustness rho [m] (< 0: leader out of view)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_failures(trials: list[dict], space: Space, path: Path) -> None:
    """One panel per parameter: every trial's robustness over the parameter's value (choices side by side, a
    little jitter), controllers by marker, trials below zero (the leader left the view) in colour, the filter's
    on top; y symlog."""
    plt = _plt()
    n = len(space.param)
    cols = min(4, n)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.0 * cols, 3.1 * rows), squeeze=False)
    ok = [t for t in trials if t.get("rho_m") is not None]
    rho = np.array([t["rho_m"] for t in ok])
    jitter = np.random.default_rng(0).uniform(-0.15, 0.15, len(ok))
    for ax, p in zip(axes.flat, space.param):
        if p.choices is not None:
            x = np.array([list(p.choices).index(t["params"][p.key]) for t in ok], float) + jitter
            ax.set_xticks(range(len(p.choices)), [str(c) for c in p.choices], fontsize=8)
        else:
            x = np.array([t["params"][p.key] for t in ok], float)
            if p.log:
                ax.set_xscale("log")
        for ctl, marker in MARKERS.items():
            m = np.array([t["controller"] == ctl for t in ok], bool)
            if not m.any():
                continue
            fail = m & (rho < 0.0)
            colour, size, alpha, z = FAILED.get(ctl, ("tab:red", 14, 0.7, 3))
            ax.scatter(x[m & ~fail], rho[m & ~fail], s=10, marker=marker, color="0.55", alpha=0.5, zorder=1,
                       label=f"{ctl}, in view")
            ax.scatter(x[fail], rho[fail], s=size, marker=marker, color=colour, alpha=alpha, zorder=z,
                       edgecolors="k" if ctl == "cbf" else "none", linewidths=0.5, label=f"{ctl}, left view")
        ax.axhline(0.0, color="k", ls="--", lw=0.8)
        ax.set_yscale("symlog", linthresh=SYMLOG_M)
        ax.set_title(p.what or p.key, fontsize=9)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    for ax in axes.flat[n:]:
        ax.axis("off")
    for row in axes:
        row[0].set_ylabel("robustness rho [m]", fontsize=8)
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper center", ncol=len(labels), fontsize=8)
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.45 / fig.get_figheight()))
    fig.savefig(path, dpi=100)
    plt.close(fig)
