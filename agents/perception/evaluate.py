"""Scores of a bearing model on a labelled dataset (the `fovguard eval` numbers).

accuracy      exact class over all images (the not-in-view class included)
within_one    predicted class within one interval of the true one; a not-in-view image only
              counts when predicted not-in-view, and vice versa
mae_deg       mean |class centre of the prediction - true phi| [deg] over images whose leader
              is in view and predicted in view (the rest is scored by the not-in-view metrics)
not_in_view_precision / not_in_view_recall   of the not-in-view class
mae_floor_deg what a perfect classifier would score (|true class centre - phi|): the
              quantisation floor of a 21-interval classifier
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from agents.perception.bearing import BearingEstimator, Precision, class_phi
from agents.perception.datasets import dataset_settings
from agents.perception.model_io import load_model
from agents.perception.train import classes_for
from common import shards
from common.config import PerceptionConfig
from common.labels import BearingClasses


def scores(classes: BearingClasses, labels: np.ndarray, pred: np.ndarray, phi: np.ndarray) -> dict:
    """Metrics of predicted vs true labels; phi is the true bearing [rad] of each image."""
    nv = classes.not_in_view
    labels, pred = np.asarray(labels, np.int64), np.asarray(pred, np.int64)
    true_in, pred_in = labels != nv, pred != nv
    both = true_in & pred_in
    within = np.where(both, np.abs(labels - pred) <= 1, labels == pred)
    err = np.abs(class_phi(classes, pred[both]) - phi[both])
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
    }


def evaluate(model_path: str | Path, data_dir: str | Path, precision: Precision | None = None,
             limit: int | None = None) -> dict:
    """Score a model file on a dataset at an inference precision (default: the robots',
    perception.mlp_precision); the model must match the dataset's camera and classes."""
    precision = precision or PerceptionConfig().mlp_precision
    meta = shards.read_meta(data_dir)
    settings = dataset_settings(meta)
    model, _ = load_model(model_path, settings)
    classes = classes_for(settings)
    data = shards.load(data_dir, limit=limit)
    pred, _ = BearingEstimator(model, classes, precision=precision).predict_batch(data.images)
    bad = int(np.sum(~np.isfinite(data.phi) & (data.labels != classes.not_in_view)))
    if bad:
        raise ValueError(f"dataset {data_dir}: {bad} in-view images have no ground-truth phi")
    return {**scores(classes, data.labels, pred, data.phi), "env": meta.get("env"), "precision": precision}
