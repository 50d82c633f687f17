"""`fovguard bench train`: where a training step of the bearing MLP spends its time.

Per image, for each batch size with glibc's default malloc and with reuse_freed_memory, the
variants alternated step by step so that machine noise hits them alike: the whole step's wall
time, its CPU time (user and system, all threads) and page faults per step, and the data part
alone (augmentation and collation, on the caller's thread). The images are random: the MLP's
cost does not depend on what they show.
"""

from __future__ import annotations

import argparse
import math
import resource
import statistics
import time

import numpy as np

from fovguard.common.config import ConfigError, FovguardConfig
from fovguard.common.labels import BearingClasses

HELP = "training step cost per image of the bearing MLP by batch size, malloc default vs reused (JSON)"
POOL = 2048  # distinct random images the batches are drawn from


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--batch", type=int, nargs="+", default=[128, 256, 512], help="batch sizes")
    p.add_argument("--steps", type=int, default=8, help="timed steps per variant (after one warm-up step)")
    p.add_argument("--threads", type=int, default=2, help="torch threads, as `fovguard train --threads`")


def _usage() -> tuple[float, float, int]:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime, r.ru_stime, r.ru_minflt


def run(args: argparse.Namespace) -> dict:
    if min(args.batch) < 1 or args.steps < 1 or args.threads < 1:
        raise ConfigError("--batch, --steps and --threads must be >= 1")
    import torch  # torch and the training code: only for this target

    from fovguard.agents.perception.augment import Augmenter
    from fovguard.agents.perception.datasets import AugmentedImages, collate
    from fovguard.agents.perception.mlp import BearingMLP
    from fovguard.agents.perception.train import reuse_freed_memory, torch_threads, train_step

    cfg = FovguardConfig()
    classes = BearingClasses.from_config(cfg.camera, cfg.estimator)
    size = cfg.estimator.image_size_px
    rng = np.random.default_rng(0)
    labels = rng.integers(0, classes.n_outputs, POOL).astype(np.uint8)
    phi = np.array([classes.centre(int(k)) if k < classes.n else math.nan for k in labels])
    items = AugmentedImages(rng.integers(0, 256, (POOL, size, size, 3), dtype=np.uint8), labels,
                            np.arange(POOL), Augmenter(classes), 0, phi)
    variants = [(b, reuse) for b in args.batch for reuse in (False, True)]
    models = {}
    for v in variants:
        torch.manual_seed(0)
        m = BearingMLP(size, classes.n_outputs)
        models[v] = (m, torch.optim.AdamW(m.parameters(), lr=1e-4, fused=True))
    samples: dict = {v: {"step": [], "cpu_user": [], "cpu_sys": [], "faults": [], "data": []} for v in variants}
    with torch_threads(args.threads):
        for step in range(args.steps + 1):
            for v in variants:
                b, reuse = v
                model, optim = models[v]
                with reuse_freed_memory(reuse):
                    t0, u0 = time.perf_counter(), _usage()
                    x, y, ph = collate([items[(step * b + i) % POOL] for i in range(b)])
                    t1 = time.perf_counter()
                    train_step(model, optim, classes, x, y, ph, 0.5)
                    t2, u1 = time.perf_counter(), _usage()
                if step == 0:
                    continue  # warm-up: first-touch of the optimiser's state
                s = samples[v]
                s["step"].append((t2 - t0) / b)
                s["data"].append((t1 - t0) / b)
                s["cpu_user"].append((u1[0] - u0[0]) / b)
                s["cpu_sys"].append((u1[1] - u0[1]) / b)
                s["faults"].append(u1[2] - u0[2])
    out = []
    for (b, reuse), s in samples.items():
        ms = {k: round(1e3 * statistics.median(s[k]), 3) for k in ("step", "data", "cpu_user", "cpu_sys")}
        out.append({"batch": b, "malloc": "reuse" if reuse else "default", "step_ms_per_image": ms["step"],
                    "data_ms_per_image": ms["data"], "cpu_user_ms_per_image": ms["cpu_user"],
                    "cpu_sys_ms_per_image": ms["cpu_sys"], "faults_per_step": int(statistics.median(s["faults"]))})
    return {"threads": args.threads, "steps": args.steps, "median_of": "steps, variants alternated", "variants": out}
