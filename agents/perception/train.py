"""Training of the bearing MLP on a common.shards dataset, reproducible from a seed.

A seeded split holds out val_frac of the images (not augmented); the training part is
augmented on the fly (agents.perception.augment). AdamW with a one-cycle learning rate,
cross-entropy loss; after every epoch the model is scored on the validation part and the
best epoch (highest exact-class accuracy, then lowest loss) is the one written to `out`.
torch runs with `threads` intra-op threads while training and is restored afterwards, and so is
glibc's malloc (reuse_freed_memory: the step's large blocks are reused, not mapped afresh).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader
from tqdm import tqdm

from fovguard.agents.perception.augment import Augmenter
from fovguard.agents.perception.datasets import AugmentedImages, collate, dataset_settings, split_indices
from fovguard.agents.perception.mlp import BearingMLP, to_tensor
from fovguard.agents.perception.model_io import load_model, save_model
from fovguard.common import shards
from fovguard.common.labels import BearingClasses


@dataclass(frozen=True)
class TrainOptions:
    epochs: int = 13
    seed: int = 0
    batch_size: int = 128
    lr: float = 1e-3
    weight_decay: float = 1e-4
    val_frac: float = 0.05
    threads: int = 2
    limit: int | None = None  # use at most this many images of the dataset
    init: str | None = None  # start from this model file's weights (fine-tuning) instead of random ones
    label_sigma: float = 0.5  # > 0: soft targets, a Gaussian of this many class widths around the true phi
    progress: bool = True


def classes_for(settings: dict) -> BearingClasses:
    """BearingClasses of a model/dataset settings dict."""
    return BearingClasses(
        psi_max_rad=0.5 * settings["hfov_rad"],
        n=settings["n_classes"],
        ascending=settings["class_order"] == "phi_ascending",
        depth_min_m=settings["depth_min_m"],
        depth_max_m=settings["depth_max_m"],
    )


_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc mallopt parameters
_MALLOC_DEFAULT = 128 * 1024  # both thresholds' glibc defaults [bytes]
_KEEP = 1 << 30  # [bytes]


@contextmanager
def reuse_freed_memory(enabled: bool = True) -> Iterator[bool]:
    """Within the block, glibc's malloc serves blocks up to 1 GiB from its heap and keeps freed
    memory there: a training step's large blocks (the 96 MB first-layer gradient, the batch's
    activations) are then reused step after step instead of being mapped afresh and page-faulted
    in, about 27,000 faults a step at batch 128 (`fovguard bench train`). Afterwards the default
    thresholds come back and the heap is trimmed. Yields whether it took effect (False off glibc)."""
    name = ctypes.util.find_library("c") if enabled else None
    libc = ctypes.CDLL(name) if name else None
    if libc is None or not hasattr(libc, "mallopt"):
        yield False
        return
    ok = bool(libc.mallopt(_M_MMAP_THRESHOLD, _KEEP)) and bool(libc.mallopt(_M_TRIM_THRESHOLD, _KEEP))
    try:
        yield ok
    finally:
        libc.mallopt(_M_MMAP_THRESHOLD, _MALLOC_DEFAULT)
        libc.mallopt(_M_TRIM_THRESHOLD, _MALLOC_DEFAULT)
        libc.malloc_trim(0)


@contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """torch's intra-op thread count is n within the block and what it was afterwards."""
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def train_step(model: BearingMLP, optim: torch.optim.Optimizer, classes: BearingClasses, x: torch.Tensor,
               y: torch.Tensor, phi: np.ndarray, label_sigma: float) -> float:
    """One optimiser step on a collated batch (x images, y labels, phi true bearings [rad]) with
    soft targets of label_sigma class widths; returns the batch's mean loss."""
    optim.zero_grad(set_to_none=True)
    target = torch.from_numpy(classes.soft_targets(y.numpy(), phi, label_sigma))  # one-hot at sigma 0
    loss = torch.nn.functional.cross_entropy(model(x), target)
    loss.backward()
    optim.step()
    return loss.item()


def _score(model: BearingMLP, images: np.ndarray, labels: np.ndarray, batch: int = 512) -> tuple[float, float]:
    """(exact-class accuracy, mean cross-entropy) of the model on uint8 images."""
    model.eval()
    correct, loss = 0, 0.0
    with torch.inference_mode():
        for i in range(0, len(images), batch):
            logits = model(to_tensor(images[i : i + batch]))
            y = torch.from_numpy(labels[i : i + batch])
            loss += float(torch.nn.functional.cross_entropy(logits, y, reduction="sum"))
            correct += int((logits.argmax(1) == y).sum())
    return correct / len(images), loss / len(images)


def train(data_dir: str | Path, out: str | Path, opts: TrainOptions = TrainOptions()) -> dict:
    """Train on data_dir, write the best checkpoint to out; returns a summary dict."""
    t0 = time.perf_counter()
    meta = shards.read_meta(data_dir)
    settings = dataset_settings(meta, Path(data_dir) / "meta.json")
    classes = classes_for(settings)
    data = shards.load(data_dir, limit=opts.limit, max_label=classes.not_in_view)
    train_idx, val_idx = split_indices(len(data), opts.val_frac, opts.seed)
    val_images, val_labels = data.images[val_idx], data.labels[val_idx]

    with torch_threads(opts.threads), reuse_freed_memory():
        torch.manual_seed(opts.seed)
        model = BearingMLP(settings["image_size"], classes.n_outputs)
        if opts.init is not None:
            model.load_state_dict(load_model(opts.init, settings)[0].state_dict())
        else:
            model.set_input_mean(data.images[train_idx])
        items = AugmentedImages(data.images, data.labels, train_idx, Augmenter(classes), opts.seed, data.phi)
        loader = DataLoader(items, batch_size=opts.batch_size, shuffle=True, collate_fn=collate,
                            generator=torch.Generator().manual_seed(opts.seed), drop_last=len(items) > opts.batch_size)
        optim = torch.optim.AdamW(model.parameters(), lr=opts.lr, weight_decay=opts.weight_decay, fused=True)
        sched = torch.optim.lr_scheduler.OneCycleLR(optim, max_lr=opts.lr, epochs=opts.epochs,
                                                    steps_per_epoch=len(loader), pct_start=0.15)
        best = {"val_accuracy": -1.0, "val_loss": float("inf"), "epoch": -1}
        history = []
        for epoch in range(opts.epochs):
            items.set_epoch(epoch)
            model.train()
            total, n = 0.0, 0
            bar = tqdm(loader, desc=f"epoch {epoch + 1}/{opts.epochs}", disable=not opts.progress, leave=False)
            for x, y, phi in bar:
                loss = train_step(model, optim, classes, x, y, phi, opts.label_sigma)
                sched.step()
                total, n = total + loss * len(y), n + len(y)
                bar.set_postfix(loss=f"{total / n:.3f}")
            acc, vloss = _score(model, val_images, val_labels)
            history.append({"epoch": epoch + 1, "train_loss": total / max(n, 1),
                            "val_accuracy": acc, "val_loss": vloss})
            if opts.progress:
                tqdm.write(f"epoch {epoch + 1}: train loss {total / max(n, 1):.4f}  "
                           f"val accuracy {acc:.4f}  val loss {vloss:.4f}")
            if (acc, -vloss) > (best["val_accuracy"], -best["val_loss"]):
                best = {"val_accuracy": acc, "val_loss": vloss, "epoch": epoch + 1}
                info = {"seed": opts.seed, "epochs": opts.epochs, "init": opts.init, "best_epoch": epoch + 1,
                        "val_accuracy": acc, "val_loss": vloss, "n_train": len(train_idx), "n_val": len(val_idx),
                        "data": str(data_dir), "env": meta.get("env")}
                save_model(out, model, settings, info)
    return {"model": str(out), **best, "n_train": len(train_idx), "n_val": len(val_idx),
            "seconds": round(time.perf_counter() - t0, 1), "history": history}
