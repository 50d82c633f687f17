"""Hosts on one machine: network namespaces joined by veth pairs to a bridge in one more namespace.

Addresses 10.213.<net>.<k> exist only inside them, so a test or an experiment can run a chain across
"hosts" (the fault campaign, the README's three-host recipe) without touching any other network.
Needs root and iproute2 (`Hosts.available`).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import time

from fovguard.deploy.processes import RunFailed


def _ip(*args: str, ns: str | None = None) -> subprocess.CompletedProcess:
    cmd = ["ip", "netns", "exec", ns, "ip", *args] if ns else ["ip", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=30)


class Hosts:
    """Network namespaces name -> address on one bridge; `cut` and `restore` a host's link."""

    def __init__(self, names: list[str]) -> None:
        self.tag = f"fg{os.getpid() % 10000}x{int(time.time() * 10) % 100}"
        self.net = 10 + os.getpid() % 200
        self.names = names
        self.ns = {n: f"{self.tag}{k}" for k, n in enumerate(names)}
        self.ip = {n: f"10.213.{self.net}.{k + 1}" for k, n in enumerate(names)}
        self._created: list[str] = []

    @staticmethod
    def available() -> str | None:
        """None when namespaces can be made here, else why not."""
        if os.geteuid() != 0:
            return "network namespaces need root"
        if shutil.which("ip") is None:
            return "iproute2 (ip) is not installed"
        return None

    def _must(self, *args: str, ns: str | None = None) -> None:
        res = _ip(*args, ns=ns)
        if res.returncode != 0:
            raise RunFailed(f"ip {' '.join(args)}: {res.stderr.strip()}")

    def __enter__(self) -> "Hosts":
        br = f"{self.tag}br"
        try:
            self._must("netns", "add", br)
            self._created.append(br)
            for cmd in (("link", "add", "br0", "type", "bridge"), ("link", "set", "br0", "up")):
                self._must(*cmd, ns=br)
            for k, name in enumerate(self.names):
                ns, a, b = self.ns[name], f"{self.tag}v{k}", f"{self.tag}p{k}"
                self._must("netns", "add", ns)
                self._created.append(ns)
                self._must("link", "add", a, "type", "veth", "peer", "name", b)
                self._must("link", "set", a, "netns", ns)
                self._must("link", "set", b, "netns", br)
                self._must("link", "set", b, "master", "br0", ns=br)
                self._must("link", "set", b, "up", ns=br)
                self._must("addr", "add", f"{self.ip[name]}/24", "dev", a, ns=ns)
                self._must("link", "set", a, "up", ns=ns)
                self._must("link", "set", "lo", "up", ns=ns)
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        for ns in reversed(self._created):
            _ip("netns", "delete", ns)
        self._created.clear()

    def _veth(self, name: str) -> str:
        return f"{self.tag}v{self.names.index(name)}"

    def cut(self, name: str) -> None:
        self._must("link", "set", self._veth(name), "down", ns=self.ns[name])

    def restore(self, name: str) -> None:
        self._must("link", "set", self._veth(name), "up", ns=self.ns[name])

    def argv(self, name: str, argv: list[str]) -> list[str]:
        return ["ip", "netns", "exec", self.ns[name], *argv]
