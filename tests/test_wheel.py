"""The distribution installs one import package, fovguard, and all of it: a wheel built from the tree holds
fovguard/ and its .dist-info only, with every module of the four layer folders under fovguard/."""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = ("common", "agents", "sim", "deploy")


def test_the_wheel_installs_only_fovguard_and_every_module_of_the_tree(tmp_path):
    src = tmp_path / "src"  # a copy: setuptools builds in the source folder (build/)
    for folder in FOLDERS:
        shutil.copytree(ROOT / folder, src / folder, ignore=shutil.ignore_patterns("__pycache__"))
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                        "-w", str(tmp_path), str(src)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    (wheel,) = tmp_path.glob("fovguard-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names}
    assert tops == {"fovguard", next(t for t in tops if t.endswith(".dist-info"))}, tops
    in_wheel = {n for n in names if n.endswith(".py")}
    in_tree = {f"fovguard/{p.relative_to(ROOT)}" for folder in FOLDERS for p in (ROOT / folder).rglob("*.py")}
    assert in_tree == in_wheel
