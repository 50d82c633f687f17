"""The experiments' runs: one `fovguard launch` each, run as a user would, on the campaign's executor, and read back
from its directory.

A run is a task (LaunchTask: launch's options and its config file's text) on the executor
(deploy/experiments/executor.py): on a worker it launches into a temporary directory, with the model and the
calibration it names as files the executor brought (FILES), and returns that directory packed (its keys left
out); the driver unpacks it into DIR/runs/<name>, so a run made on a cluster leaves what a local one does.
"""

from __future__ import annotations

import io
import json
import shlex
import subprocess
import tarfile
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fovguard.deploy.experiments.executor import Asset, Executor, LocalExecutor
from fovguard.deploy.processes import CLI, RunFailed

FILES = ("--config", "--model", "--calibration")  # launch's options that name a file the worker must have


@dataclass
class Run:
    """A finished run: its name, metrics.json and record.npz."""

    name: str
    metrics: dict
    record: dict


@dataclass(frozen=True)
class LaunchTask:
    """One run: its name, launch's options (no --out; the value of a FILES option is a key of the shared assets,
    CONFIG for the config text below) and the text of its config file."""

    name: str
    argv: tuple[str, ...]
    config: str | None = None


CONFIG = "@config"  # the value of --config in LaunchTask.argv: the task's own config text


def launch_argv(cmd: list[str]) -> tuple[list[str], dict[str, Path]]:
    """(argv with each file option's value replaced by its asset key, {key: path}) of a `fovguard launch` command
    line as the experiments build it ([*CLI, "launch", ...], without --out)."""
    argv, files = list(cmd[len(CLI) + 1:]), {}
    for i, a in enumerate(argv[:-1]):
        if a in FILES and a != "--config":
            files[argv[i + 1]] = Path(argv[i + 1])
    return argv, files


def launch_task(shared: dict[str, Asset], task: LaunchTask) -> dict:
    """On a worker: the launch in a temporary directory; its exit status, last line and packed directory."""
    with tempfile.TemporaryDirectory(prefix=f"fovguard-{task.name}-") as tmp:
        d = Path(tmp)
        argv = list(task.argv)
        for i, a in enumerate(argv[:-1]):
            if a == "--config" and argv[i + 1] == CONFIG:
                (d / "scenario.toml").write_text(task.config or "")
                argv[i + 1] = str(d / "scenario.toml")
            elif a in FILES and argv[i + 1] in shared:
                argv[i + 1] = str(shared[argv[i + 1]].path())
        r = subprocess.run([*CLI, "launch", *argv, "--out", str(d / "run")], capture_output=True, text=True)
        tail = (r.stderr or r.stdout).strip().splitlines()[-1:] or ["no output"]
        buf = io.BytesIO()
        if (d / "run").is_dir():
            with tarfile.open(fileobj=buf, mode="w:gz") as tar:
                tar.add(d / "run", arcname=".", filter=lambda m: None if m.name.startswith("./keys") else m)
        return {"returncode": r.returncode, "last_line": tail[0][:300], "tar": buf.getvalue()}


def launch_runs(runs: list[tuple[str, list[str], Path]], reuse: bool, executor: Executor | None = None,
                config_text: dict[str, str] | None = None) -> list[Run]:
    """Each (name, cmd, d): cmd a `fovguard launch ...` without --out, run into d on the executor (default: this
    process) and read; with reuse a complete run already in d is read instead. config_text: a run's config file
    text by name (else its --config file is read here). RunFailed with the run's last line when one fails."""
    todo, tasks, files = [], [], {}
    for name, cmd, d in runs:
        done = d / "metrics.json"
        if reuse and done.is_file() and json.loads(done.read_text()).get("completed"):
            continue
        argv, paths = launch_argv(cmd)
        files.update(paths)
        text = (config_text or {}).get(name)
        if "--config" in argv:
            i = argv.index("--config") + 1
            text = text if text is not None else Path(argv[i]).read_text()
            argv[i] = CONFIG
        print(f"[report] {name}: {shlex.join(cmd[2:])}", flush=True)
        todo.append((name, d))
        tasks.append(LaunchTask(name, tuple(argv), text))
    if tasks:
        shared = {key: Asset.of(p) for key, p in files.items()}
        results = (executor or LocalExecutor(1)).map(launch_task, tasks, shared, desc="runs", progress=False)
        for (name, d), res in zip(todo, results):
            if res["tar"]:
                d.mkdir(parents=True, exist_ok=True)
                with tarfile.open(fileobj=io.BytesIO(res["tar"]), mode="r:gz") as tar:
                    tar.extractall(d, filter="data")
            if res["returncode"] != 0 or not (d / "metrics.json").is_file():
                raise RunFailed(f"run {name} failed (exit {res['returncode']}): {res['last_line']}")
    return [read_run(name, d) for name, _, d in runs]


def read_run(name: str, d: Path) -> Run:
    with np.load(d / "record.npz", allow_pickle=False) as z:
        record = {k: z[k] for k in z.files}
    return Run(name, json.loads((d / "metrics.json").read_text()), record)


def launch_run(name: str, cmd: list[str], d: Path, reuse: bool, executor: Executor | None = None) -> Run:
    """launch_runs of one run."""
    return launch_runs([(name, cmd, d)], reuse, executor)[0]
