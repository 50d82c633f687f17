"""docker-compose.yml validates, and each fovguard service's command, run locally with its
environment, starts and connects (through a local Zenoh router standing in for the router image)."""

import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest
import zenoh

from conftest import CLI, free_port

ROOT = Path(__file__).resolve().parents[1]
COMPOSE = ROOT / "docker-compose.yml"


def _compose_config(**env: str) -> dict:
    """The resolved compose file (validated by docker-compose), as a dict; env: compose variables."""
    exe = shutil.which("docker-compose")
    if exe is None:
        pytest.skip("docker-compose is not installed (Debian package docker-compose; `make system-deps`)")
    clean = {k: v for k, v in os.environ.items() if not k.startswith("FOVGUARD_")}
    res = subprocess.run([exe, "-f", str(COMPOSE), "config"], capture_output=True, text=True, timeout=120, cwd=ROOT,
                         env={**clean, **env})
    assert res.returncode == 0, res.stderr
    # docker-compose itself depends on PyYAML, so the system python that runs it can parse its output.
    head = Path(exe).read_text(errors="replace").splitlines()[0]
    py = head[2:].strip() if head.startswith("#!") else "python3"
    parsed = subprocess.run([py, "-c", "import json, sys, yaml; print(json.dumps(yaml.safe_load(sys.stdin)))"],
                            input=res.stdout, capture_output=True, text=True, timeout=60)
    if parsed.returncode != 0:
        pytest.skip(f"no YAML parser next to docker-compose ({py})")
    return json.loads(parsed.stdout)


def test_compose_file_validates_and_has_the_chain():
    cfg = _compose_config()
    s = cfg["services"]
    assert {"keys", "router", "model", "sim", "robot0", "robot1", "robot2"} <= set(s)
    assert s["router"]["image"].startswith("eclipse/zenoh")
    assert s["router"]["command"] == ["-c", "/keys/router.json5"]  # TLS and access control, made by `keys`
    assert s["router"]["depends_on"]["keys"]["condition"] == "service_completed_successfully"
    res = subprocess.run(["sh", "-n", "-c", s["keys"]["command"][0]], capture_output=True, text=True)
    assert res.returncode == 0 and "fovguard keys --robots 3 --run compose --out /keys" in s["keys"]["command"][0]
    for name in ("sim", "robot0", "robot1", "robot2"):
        assert s[name]["environment"]["FOVGUARD_CONNECT"] == "tls/router:7447"
        assert s[name]["environment"]["FOVGUARD_KEYS"] == "/keys" and "--insecure" not in s[name]["command"]
        assert s[name]["depends_on"]["keys"]["condition"] == "service_completed_successfully"
        assert s[name]["depends_on"]["model"]["condition"] == "service_completed_successfully"
        assert any(v.startswith("models") or "/models" in str(v) for v in map(str, s[name]["volumes"]))
    assert (ROOT / s["sim"]["build"]["dockerfile"]).exists()
    res = subprocess.run(["sh", "-n", "-c", s["model"]["command"][0]], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr  # the one-shot model service's shell command parses
    # today's defaults behind the variables
    assert s["sim"]["image"] == s["model"]["image"] == "fovguard:latest"
    assert s["sim"]["build"]["args"]["BASE_IMAGE"] == "python:3.11-slim"
    assert s["sim"]["build"]["args"]["TORCH_INDEX_URL"] == "https://download.pytorch.org/whl/cpu"
    assert "--n 42000" in s["model"]["command"][0] and "--epochs 13" in s["model"]["command"][0]  # make demo's recipe
    assert s["sim"]["command"][s["sim"]["command"].index("--duration") + 1] == "70"  # the stage schedule
    assert "runs" in cfg["volumes"] and "models" in cfg["volumes"]


def test_compose_variables_point_images_elsewhere_and_shorten_the_run():
    """What an air-gapped site and `make compose-test` set: image names, build args, a quick run."""
    s = _compose_config(FOVGUARD_IMAGE="registry.example/fovguard:1",
                        FOVGUARD_ZENOH_IMAGE="registry.example/zenoh:1.10.0",
                        FOVGUARD_BASE_IMAGE="registry.example/python:3.11-slim", FOVGUARD_TORCH_INDEX_URL="",
                        FOVGUARD_DATASET_N="400", FOVGUARD_TRAIN_EPOCHS="1", FOVGUARD_DURATION="5",
                        FOVGUARD_CLOCK="lockstep", FOVGUARD_ROUTER_PORT="127.0.0.1:17447")["services"]
    assert s["router"]["image"] == "registry.example/zenoh:1.10.0"
    for name in ("model", "sim", "robot0", "robot1", "robot2"):
        assert s[name]["image"] == "registry.example/fovguard:1"
        assert s[name]["build"]["args"]["BASE_IMAGE"] == "registry.example/python:3.11-slim"
        assert s[name]["build"]["args"]["TORCH_INDEX_URL"] == ""  # pip's own configuration decides
    assert "--n 400" in s["model"]["command"][0] and "--epochs 1" in s["model"]["command"][0]
    assert s["sim"]["command"][s["sim"]["command"].index("--duration") + 1] == "5"
    for name in ("sim", "robot0", "robot1", "robot2"):
        assert "runtime.clock=lockstep" in s[name]["command"]
    port = s["router"]["ports"][0]
    assert "17447" in str(port) and "127.0.0.1" in str(port)


def test_dockerfile_hides_no_failure_and_runs_as_a_user():
    text = (ROOT / "deploy" / "Dockerfile").read_text()
    assert "|| true" not in text and "; true" not in text
    assert "ARG BASE_IMAGE=python:3.11-slim" in text
    assert "ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu" in text
    assert [ln for ln in text.splitlines() if ln.startswith("USER ")][-1] == "USER fovguard"  # the final stage's user


def test_each_service_command_starts_and_connects_through_a_router(tmp_path):
    cfg = _compose_config()
    port, run = free_port(), f"compose{os.getpid()}"
    model = ROOT / "models" / "oval.pt"
    oracle = [] if model.exists() else ["--set", "security.truth_to_robots=true"]  # see the substitution below
    keys = tmp_path / "keys"  # what the keys service makes, for this run's name
    res = subprocess.run([*CLI, "keys", "--robots", "3", "--run", run, "--out", str(keys),
                          *(["--truth-to-robots"] if oracle else [])], capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    conf = json.loads((keys / "router.json5").read_text())
    conf["listen"]["endpoints"] = [f"tls/127.0.0.1:{port}"]
    router = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))  # stands in for the eclipse/zenoh container
    procs = {}
    try:
        for name in ("robot0", "robot1", "robot2", "sim"):
            svc = cfg["services"][name]
            argv = [str(a) for a in svc["command"]]
            argv = [str(tmp_path / Path(a).name) if a.startswith("/runs/") else a for a in argv]
            if "/models/oval.pt" in argv:
                if model.exists():
                    argv = [str(model) if a == "/models/oval.pt" else a for a in argv]
                else:  # stated substitution: no trained model in this checkout yet
                    i = argv.index("--model")
                    del argv[i:i + 2]
                    argv[argv.index("learned")] = "oracle"
            if name == "sim":
                argv += ["--duration", "2", "--set", "camera.width_px=160", "--set", "camera.height_px=120", *oracle]
            else:
                argv += ["--set", "camera.width_px=160", "--set", "camera.height_px=120", *oracle]
            env = dict(os.environ, **{k: str(v) for k, v in svc["environment"].items()})
            env["FOVGUARD_CONNECT"] = f"tls/127.0.0.1:{port}"  # the router's host name, resolved locally
            env["FOVGUARD_RUN"], env["FOVGUARD_KEYS"] = run, str(keys)
            procs[name] = subprocess.Popen([*CLI, *argv], env=env, cwd=ROOT,
                                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        outs = {n: p.communicate(timeout=240) for n, p in procs.items()}
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
        router.close()
    for n, p in procs.items():
        assert p.returncode == 0, (n, outs[n][1][-1500:])
    sim = json.loads(outs["sim"][0].strip().splitlines()[-1])
    assert sim["ticks"] == 60 and sim["lockstep_timeouts"] == 0
    for n in ("robot0", "robot1", "robot2"):
        res = json.loads(outs[n][0].strip().splitlines()[-1])
        assert res["steps"] >= 55, (n, res)  # it received the sim's ticks through the router and answered
