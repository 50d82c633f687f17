"""Pair plots in the paper's layout: alpha (top), L (middle), phi (bottom) against time.

CBF solid, baseline dashed; set points and FOV bounds dashed black; stage boundaries dotted.
Inputs are the per-step arrays described in sim/metrics.py, one dict per controller.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from fovguard.common.config import FovguardConfig  # noqa: E402
from fovguard.common.mission import StageSchedule  # noqa: E402

_STYLE = {"cbf": dict(color="tab:blue", ls="-", lw=1.6), "baseline": dict(color="tab:orange", ls="--", lw=1.6)}
_LABEL = {"cbf": "CBF-QP (proposed)", "baseline": "baseline (no filter)"}
PAIRS_PER_ROW = 3  # a 10-robot chain draws 3 x 3 pairs instead of one strip of 9


def plot_pairs(
    runs: dict[str, dict], cfg: FovguardConfig, out: str | Path, pairs: list[int] | None = None, title: str = ""
) -> Path:
    """Write a PNG with one column per follower pair (0-based pair indices in `pairs`), at most
    PAIRS_PER_ROW columns side by side; longer chains continue in further rows."""
    first = next(iter(runs.values()))
    n_pairs = np.asarray(first["truth"]).shape[1]
    pairs = list(range(n_pairs)) if pairs is None else pairs
    cols, blocks = min(len(pairs), PAIRS_PER_ROW), -(-len(pairs) // PAIRS_PER_ROW)
    fig, axes = plt.subplots(3 * blocks, cols, figsize=(6.2 * cols, 7.5 * blocks), sharex=True, squeeze=False)
    psi, cam = cfg.camera.psi_max_rad, cfg.camera
    t_end = max(float(np.asarray(a["t"])[-1]) for a in runs.values())
    spans = StageSchedule.from_config(cfg.scenario).spans_until(t_end)
    for c in range(len(pairs), blocks * cols):  # empty places of the last row
        for ax in axes[3 * (c // cols): 3 * (c // cols) + 3, c % cols]:
            ax.set_visible(False)
    for c, j in enumerate(pairs):
        row = 3 * (c // cols)
        ax_a, ax_L, ax_p = axes[row:row + 3, c % cols]
        for name, a in runs.items():
            t, tr = np.asarray(a["t"]), np.asarray(a["truth"])
            style = _STYLE.get(name, {})
            # Unwrapped, so that an angle crossing +-pi is a continuous line, not a vertical jump.
            ax_a.plot(t, np.unwrap(tr[:, j, 1]), label=_LABEL.get(name, name), **style)
            ax_L.plot(t, tr[:, j, 0], **style)
            ax_p.plot(t, np.unwrap(tr[:, j, 2]), **style)
        a = first
        t, sp = np.asarray(a["t"]), np.asarray(a["setpoint"])
        ax_a.plot(t, sp[:, j, 1], "k--", lw=1.0, label="set point")
        ax_L.plot(t, sp[:, j, 0], "k--", lw=1.0, label="set point")
        ax_L.axhline(cam.depth_min_m, color="k", ls=":", lw=1.0, label="depth range")
        for bound in (-psi, psi):
            ax_p.axhline(bound, color="k", ls="--", lw=1.0, label="FOV bound" if bound > 0 else None)
        for ax in (ax_a, ax_L, ax_p):
            for lo, _ in spans[1:]:
                ax.axvline(lo, color="0.5", ls=":", lw=1.0)
            ax.grid(alpha=0.3)
        for k, (lo, hi) in enumerate(spans):
            ax_a.text((lo + hi) / 2, 1.02, f"stage {k + 1}", transform=ax_a.get_xaxis_transform(),
                      ha="center", fontsize=9)
        ax_a.set_ylabel("alpha [rad]")
        ax_L.set_ylabel("L [m]")
        ax_p.set_ylabel("phi [rad]")
        ax_p.set_xlabel("time [s]")
        ax_a.set_title(f"pair {j + 1}: robot {j} leads robot {j + 1}", pad=16)
        ax_a.set_ylim(-1.6, 1.6)
        ax_L.set_ylim(0.0, max(4.0, 1.5 * float(np.nanmax(sp[:, j, 0]))))
        ax_p.set_ylim(-1.6, 1.6)
        ax_a.legend(loc="lower left", fontsize=8)
        ax_L.legend(loc="upper left", fontsize=8)
        ax_p.legend(loc="lower left", fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.35 / fig.get_figheight()) if title else None)  # room for the title
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
