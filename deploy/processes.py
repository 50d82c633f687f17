"""Process supervision of a local run: free ports, and the child processes started, watched and
stopped together (also on Ctrl-C or SIGTERM; children die with the launcher through
PR_SET_PDEATHSIG)."""

from __future__ import annotations

import ctypes
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Callable

CLI = (sys.executable, "-m", "fovguard.deploy.cli")  # the `fovguard` command, as this interpreter runs it


class RunFailed(RuntimeError):
    """A run that produced nothing to report (one-line reason naming the logs)."""


def free_port() -> int:
    """A TCP port on 127.0.0.1 that is free now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def die_with_parent() -> None:
    """preexec_fn: SIGTERM this child when the launcher dies, so nothing is orphaned."""
    libc = ctypes.CDLL("libc.so.6", use_errno=True)
    libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


class Children:
    """The run's child processes (`fovguard sim` and `agent`): started with their logs in
    out/logs, watched, and stopped together; each dies with the launcher."""

    def __init__(self, out: Path) -> None:
        self.out = out
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: dict[str, Path] = {}

    def spawn(self, name: str, argv: list[str]) -> subprocess.Popen:
        log = self.out / "logs" / f"{name.replace('/', '_')}.log"
        log.parent.mkdir(parents=True, exist_ok=True)
        fh = open(log, "w")
        # The run's resolved config is a child's whole configuration: no FOVGUARD_* defaults from here.
        env = {k: v for k, v in os.environ.items() if not k.startswith("FOVGUARD_")}
        env["PYTHONUNBUFFERED"] = "1"
        proc = subprocess.Popen([*CLI, *argv], stdout=fh, stderr=subprocess.STDOUT,
                                env=env, preexec_fn=die_with_parent, start_new_session=True)
        fh.close()
        self.procs[name] = proc
        self.logs[name] = log
        return proc

    def last_line(self, name: str) -> str:
        """The last non-empty line of a child's log (its one-line reason when it failed)."""
        try:
            lines = [ln.strip() for ln in self.logs[name].read_text(errors="replace").splitlines() if ln.strip()]
        except OSError:
            return ""
        return lines[-1][:300] if lines else ""

    def died(self, codes: dict[str, int | None]) -> list[str]:
        """One line per child that exited non-zero: its status, its last words and its log."""
        return [f"{name} exited with status {code}: {self.last_line(name) or '(no output)'} (log: {self.logs[name]})"
                for name, code in codes.items() if code not in (0, None)]

    def wait(self, stop: threading.Event, timeout_s: float, started: Callable[[], bool]) -> bool:
        """Wait for the sim to finish and every robot to exit; False if stopped or timed out.

        Before the run has started (started() is False) a child that exits fails the launch at once
        (RunFailed with its one-line reason and its log): the clock must not start without it."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not stop.is_set():
            if not started():
                gone = {name: p.poll() for name, p in self.procs.items() if p.poll() is not None}
                if gone:
                    raise RunFailed("; ".join(self.died(gone)) or f"{', '.join(gone)} exited before the run started")
            sim = self.procs["sim"].poll()
            if sim is not None:
                grace = time.monotonic() + 10.0
                while time.monotonic() < grace and any(p.poll() is None for p in self.procs.values()):
                    time.sleep(0.1)
                return sim == 0
            time.sleep(0.1)
        return False

    def shutdown(self) -> dict[str, int | None]:
        """SIGINT every live child, then SIGTERM, then SIGKILL; returns exit codes."""
        for sig, wait_s in ((signal.SIGINT, 5.0), (signal.SIGTERM, 3.0), (signal.SIGKILL, 2.0)):
            live = [p for p in self.procs.values() if p.poll() is None]
            if not live:
                break
            for p in live:
                try:
                    p.send_signal(sig)
                except ProcessLookupError:
                    pass
            end = time.monotonic() + wait_s
            while time.monotonic() < end and any(p.poll() is None for p in live):
                time.sleep(0.05)
        return {name: p.poll() for name, p in self.procs.items()}
