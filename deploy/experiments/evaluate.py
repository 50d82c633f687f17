"""Scores of a bearing model on a labelled dataset (the `fovguard eval` numbers).

accuracy      exact class over all images (the not-in-view class included)
within_one    predicted class within one interval of the true one; a not-in-view image only
              counts when predicted not-in-view, and vice versa
mae_deg       mean |bearing read - true phi| [deg] over images whose leader is in view and
              predicted in view (the rest is scored by the not-in-view metrics); the bearing read
              is what the robot uses (common.labels.BearingClasses.bearing), or the class centre
              for a classifier without probabilities
not_in_view_precision / not_in_view_recall   of the not-in-view class
mae_floor_deg what a perfect classifier read by class centres would score (|true class
              centre - phi|): the quantisation floor of a 21-interval argmax
accuracy_by_distance  exact-class accuracy of the in-view images by distance band, "lo-hi" [m]
mae_by_distance_deg   mae_deg by the same bands (in view and predicted in view; a band with
              no such image is left out)
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from fovguard.agents.perception.bearing import BearingEstimator, Precision, class_phi
from fovguard.agents.perception.datasets import dataset_settings
from fovguard.agents.perception.model_io import check_settings, load_model, settings_from_config
from fovguard.agents.perception.train import classes_for
from fovguard.common import shards
from fovguard.common.config import FovguardConfig, PerceptionConfig
from fovguard.common.labels import BearingClasses

DISTANCE_EDGES_M = (1.0, 2.0, 4.0, 6.0)  # inner edges of the bands; D_min and D_max close them


def distance_bands(classes: BearingClasses, L: np.ndarray) -> dict[str, np.ndarray]:
    """{"lo-hi": mask of L [m] in [lo, hi)} for the bands D_min, DISTANCE_EDGES_M..., D_max (the
    last band closed)."""
    L = np.asarray(L, np.float64)
    edges = [classes.depth_min_m, *(e for e in DISTANCE_EDGES_M if classes.depth_min_m < e < classes.depth_max_m),
             classes.depth_max_m]
    last = len(edges) - 2
    return {f"{lo:g}-{hi:g}": (L >= lo) & ((L <= hi) if i == last else (L < hi))
            for i, (lo, hi) in enumerate(zip(edges[:-1], edges[1:]))}


def accuracy_by_distance(classes: BearingClasses, labels: np.ndarray, pred: np.ndarray, L: np.ndarray) -> dict:
    """{"lo-hi": exact-class accuracy} over in-view images with L [m] in the band (distance_bands);
    a band without images is left out."""
    labels, pred = np.asarray(labels, np.int64), np.asarray(pred, np.int64)
    inside = labels != classes.not_in_view
    return {band: float(np.mean(labels[m] == pred[m]))
            for band, mask in distance_bands(classes, L).items() if (m := inside & mask).any()}


def mae_by_distance(classes: BearingClasses, labels: np.ndarray, pred: np.ndarray, phi: np.ndarray,
                    phi_read: np.ndarray, L: np.ndarray) -> dict:
    """{"lo-hi": mean |phi_read - phi| [deg]} over images in view and predicted in view with L [m]
    in the band (distance_bands); a band without such images is left out."""
    labels, pred = np.asarray(labels, np.int64), np.asarray(pred, np.int64)
    both = (labels != classes.not_in_view) & (pred != classes.not_in_view)
    err = np.abs(np.asarray(phi_read, np.float64) - np.asarray(phi, np.float64))
    return {band: float(np.degrees(err[m].mean()))
            for band, mask in distance_bands(classes, L).items() if (m := both & mask).any()}


def scores(classes: BearingClasses, labels: np.ndarray, pred: np.ndarray, phi: np.ndarray,
           L: np.ndarray | None = None, phi_read: np.ndarray | None = None) -> dict:
    """Metrics of predicted vs true labels; phi is the true bearing [rad] of each image, L its
    distance [m] (for the by-distance scores, left out without it) and phi_read the bearing [rad]
    the classifier reads (the predicted class centres when None)."""
    nv = classes.not_in_view
    labels, pred = np.asarray(labels, np.int64), np.asarray(pred, np.int64)
    phi_read = class_phi(classes, pred) if phi_read is None else np.asarray(phi_read, np.float64)
    true_in, pred_in = labels != nv, pred != nv
    both = true_in & pred_in
    within = np.where(both, np.abs(labels - pred) <= 1, labels == pred)
    err = np.abs(phi_read[both] - phi[both])
    floor = np.abs(class_phi(classes, labels[true_in]) - phi[true_in])
    tp = int(np.sum(~true_in & ~pred_in))

    def ratio(a: int, b: int) -> float:
        return a / b if b else math.nan

    return {
        "n": int(len(labels)),
        "accuracy": float(np.mean(labels == pred)),
        "within_one": float(np.mean(within)),
        "mae_deg": float(np.degrees(err.mean())) if len(err) else math.nan,
        "mae_n": int(both.sum()),
        "not_in_view_precision": ratio(tp, int((~pred_in).sum())),
        "not_in_view_recall": ratio(tp, int((~true_in).sum())),
        "not_in_view_n": int((~true_in).sum()),
        "mae_floor_deg": float(np.degrees(floor.mean())) if len(floor) else math.nan,
        **({"accuracy_by_distance": accuracy_by_distance(classes, labels, pred, L),
            "mae_by_distance_deg": mae_by_distance(classes, labels, pred, phi, phi_read, L)} if L is not None else {}),
    }


def evaluate(model_path: str | Path, data_dir: str | Path, precision: Precision | None = None,
             limit: int | None = None) -> dict:
    """Score a model file on a dataset at an inference precision (default: the robots',
    perception.mlp_precision); the model must match the dataset's camera and classes."""
    precision = precision or PerceptionConfig().mlp_precision
    meta = shards.read_meta(data_dir)
    settings = dataset_settings(meta, Path(data_dir) / "meta.json")
    model, _ = load_model(model_path, settings)
    classes = classes_for(settings)
    data = shards.load(data_dir, limit=limit, max_label=classes.not_in_view)
    pred, _, phi_read = BearingEstimator(model, classes, precision=precision).predict_batch(data.images)
    bad = int(np.sum(~np.isfinite(data.phi) & (data.labels != classes.not_in_view)))
    if bad:
        raise ValueError(f"dataset {data_dir}: {bad} in-view images have no ground-truth phi")
    return {**scores(classes, data.labels, pred, data.phi, data.L, phi_read), "env": meta.get("env"),
            "precision": precision}


def silhouette_bound(data_dir: str | Path, cfg: FovguardConfig, limit: int | None = None,
                     progress: bool = True) -> dict:
    """The same scores for sim.silhouette's centroid classifier on a dataset made with cfg:
    what a perfect segmentation of the leader gives, a ceiling for an image-only classifier."""
    from fovguard.sim.silhouette import silhouette_predictions  # pybullet: only for this analysis

    meta = shards.read_meta(data_dir)
    settings = dataset_settings(meta, Path(data_dir) / "meta.json")
    check_settings(settings, settings_from_config(cfg), f"dataset {data_dir}")
    data = shards.load(data_dir, limit=limit, max_label=classes_for(settings).not_in_view)
    pred = silhouette_predictions(meta, len(data), cfg, data.labels, progress, source=Path(data_dir) / "meta.json")
    return {**scores(classes_for(settings), data.labels, pred, data.phi, data.L), "env": meta.get("env"),
            "classifier": "silhouette centroid"}


def plot_by_distance(result: dict, out: Path, title: str) -> None:
    """Bars by distance band: the in-view exact-class accuracy (left) and the bearing MAE (right)
    of the model and, when the result holds one, of its silhouette bound."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    series = [(f"model ({100 * result['accuracy']:.1f} %, MAE {result['mae_deg']:.2f} deg)", result, "tab:blue")]
    if "silhouette_bound" in result:
        b = result["silhouette_bound"]
        series.append((f"true-mask centroid ({100 * b['accuracy']:.1f} %, not-in-view given)", b, "tab:grey"))
    bands = list(result["accuracy_by_distance"])
    x = np.arange(len(bands))
    width = 0.8 / len(series)
    fig, (ax, ax_mae) = plt.subplots(1, 2, figsize=(11, 3.8))
    for k, (label, r, colour) in enumerate(series):
        at = x + (k - (len(series) - 1) / 2) * width
        ax.bar(at, [100 * r["accuracy_by_distance"].get(b, np.nan) for b in bands], width, label=label, color=colour)
        ax_mae.bar(at, [r.get("mae_by_distance_deg", {}).get(b, np.nan) for b in bands], width, color=colour)
    for a in (ax, ax_mae):
        a.set_xticks(x, [f"{b} m" for b in bands])
        a.set_xlabel("distance L")
        a.grid(axis="y", alpha=0.3)
    ax.set_ylim(0, 118)
    ax.set_yticks(range(0, 101, 20))
    ax.set_ylabel("in-view exact-class accuracy [%]")
    ax.legend(loc="upper center", ncol=len(series), fontsize="small", frameon=False)
    ax_mae.set_ylabel("bearing MAE [deg]")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
