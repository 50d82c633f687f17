#!/usr/bin/env bash
# `make compose-test`: build the image and run docker-compose.yml itself with podman + podman-compose.
#
# Unattended on a fresh Debian machine (root, apt): installs podman, podman-compose (PyPI, into the
# project venv) and, when needed, runc and debootstrap; builds a local Debian base image when the
# default base cannot be pulled; builds the project's image through the compose file's `build:`
# sections; stands in for the router image when it cannot be pulled (the project's image running
# a Zenoh router from the eclipse-zenoh wheel, same `-c router.json5` interface); then runs the
# compose file twice, unmodified but for its variables: a quick model (400 images, one epoch),
# 5 simulated seconds on the lockstep clock. Checks: every service exited 0, the Rerun parts on
# the runs volume (merged and verified), every robot stepped, the model trained exactly once.
# Outputs (logs, parts, merged run.rrd): runs/compose-test/. Exit 0 only when all checks pass.
set -euo pipefail
cd "$(dirname "$0")/.."

BIN=${BIN:-.venv/bin}
PROJECT=${COMPOSE_TEST_PROJECT:-fovguardci}
STATE=${COMPOSE_TEST_STATE:-/var/tmp/fovguard-compose-test}
OUT=runs/compose-test
LOCAL_BASE=localhost/fovguard-base:bookworm
STANDIN=localhost/fovguard-zenoh-standin:latest
SERVICES=(model sim robot0 robot1 robot2)
export FOVGUARD_IMAGE=${FOVGUARD_IMAGE:-fovguard:latest}
export FOVGUARD_DATASET_N=${FOVGUARD_DATASET_N:-400} FOVGUARD_TRAIN_EPOCHS=${FOVGUARD_TRAIN_EPOCHS:-1}
export FOVGUARD_DURATION=${FOVGUARD_DURATION:-5} FOVGUARD_CLOCK=${FOVGUARD_CLOCK:-lockstep}

t_start=$SECONDS
log() { printf '[compose-test %4ds] %s\n' $((SECONDS - t_start)) "$*"; }
die() { log "FAIL: $*"; exit 1; }
apt_install() {  # apt_install PACKAGE...: Debian packages, when we may
  [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null || die "need root and apt-get to install $*"
  log "installing $* (apt)"
  if [ ! -e "$STATE/.apt-updated" ]; then apt-get update -qq >>"$OUT/apt.log" 2>&1 && touch "$STATE/.apt-updated"; fi
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "$@" >>"$OUT/apt.log" 2>&1 || die "apt-get install $* failed (see $OUT/apt.log)"
}
mkdir -p "$STATE" "$OUT"
rm -f "$STATE/.apt-updated"

# --- 1. podman, podman-compose (>= 1.1: it honours service_completed_successfully) ------------
command -v podman >/dev/null || apt_install podman
PC=$BIN/podman-compose
if ! "$PC" version 2>/dev/null | grep -Eq 'podman-compose version 1\.([1-9]|[1-9][0-9])\.'; then
  log "installing podman-compose 1.6.0 (PyPI) into $BIN"
  "$BIN/pip" install --quiet podman-compose==1.6.0 2>&1 | { grep -v "^WARNING: Location" || true; }
fi

# --- 2. containers.conf: default ulimits within this machine's hard limits -----------------------
if [ -z "${CONTAINERS_CONF:-}" ]; then
  cap() { local hard=$1 want=$2; [ "$hard" = unlimited ] || [ "$hard" -ge "$want" ] && echo "$want" || echo "$hard"; }
  nofile=$(cap "$(ulimit -Hn)" 20000) nproc=$(cap "$(ulimit -Hu)" 32768)
  export CONTAINERS_CONF=$STATE/containers.conf
  if [ ! -s "$CONTAINERS_CONF" ]; then
    printf '[containers]\ndefault_ulimits = ["nofile=%s:%s", "nproc=%s:%s"]\n' \
      "$nofile" "$nofile" "$nproc" "$nproc" > "$CONTAINERS_CONF"
  fi
fi
log "podman $(podman --version | awk '{print $3}'), $("$PC" version | awk '/podman-compose/{print $3}'), CONTAINERS_CONF=$CONTAINERS_CONF"

# --- 3. the base image: pulled, else a local Debian bookworm (debootstrap + podman import) ------
BASE=${FOVGUARD_BASE_IMAGE:-python:3.11-slim}
if ! podman image exists "$BASE" && ! timeout 300 podman pull -q "$BASE" >/dev/null 2>"$OUT/pull-base.err"; then
  log "base $BASE cannot be pulled ($(tail -1 "$OUT/pull-base.err" | cut -c1-120)); using $LOCAL_BASE"
  BASE=$LOCAL_BASE
  if ! podman image exists "$BASE"; then
    command -v debootstrap >/dev/null || apt_install debootstrap
    mirror=$(grep -hoE '^(URIs:|deb) +https?://[^ ]+/debian/?( |$)' /etc/apt/sources.list /etc/apt/sources.list.d/* 2>/dev/null \
             | awk '{print $2}' | head -1 || true)
    mirror=${mirror:-http://deb.debian.org/debian}
    log "debootstrap --variant=minbase bookworm from $mirror"
    rm -rf "$STATE/rootfs"
    debootstrap --variant=minbase --include=python3,python3-venv,ca-certificates bookworm "$STATE/rootfs" "$mirror" \
      > "$OUT/debootstrap.log" 2>&1 || die "debootstrap failed (see $OUT/debootstrap.log)"
    rm -rf "$STATE/rootfs/var/cache/apt/archives/"*.deb "$STATE/rootfs/var/lib/apt/lists/"*
    tar -C "$STATE/rootfs" -c . | podman import -q --change 'ENV LANG=C.UTF-8' --change 'CMD ["python3"]' - "$BASE" >/dev/null
    rm -rf "$STATE/rootfs"
  fi
fi
export FOVGUARD_BASE_IMAGE=$BASE

# The OCI runtime: Debian's crun refuses hybrid cgroup hierarchies; runc runs there.
if ! podman run --rm --network none "$BASE" true 2>"$OUT/runtime.err"; then
  { [ "$CONTAINERS_CONF" != "$STATE/containers.conf" ] || grep -q 'runtime = "runc"' "$CONTAINERS_CONF"; } \
    && die "containers do not start (CONTAINERS_CONF=$CONTAINERS_CONF): $(tail -1 "$OUT/runtime.err")"
  log "containers do not start with the default runtime ($(tail -1 "$OUT/runtime.err" | cut -c1-100)); using runc"
  command -v runc >/dev/null || apt_install runc
  printf '[engine]\nruntime = "runc"\n' >> "$CONTAINERS_CONF"
  podman run --rm --network none "$BASE" true || die "containers do not start with runc either"
fi

# --- 4. the torch source and pip inside the build: this machine's pip configuration --------------
# With a pip configuration on the host (a mirror, find-links, a CA bundle), the build uses it: the
# files and the local folders it names are mounted read-only into the build, and the Dockerfile's
# TORCH_INDEX_URL is emptied so pip's own configuration decides. Without one: PyTorch's CPU index.
BUILD_ARGS=()
mount_ro() {  # mount_ro PATH [TARGET]: once, when PATH exists
  local m="$1:${2:-$1}:ro"
  [ -e "$1" ] && [[ " ${BUILD_ARGS[*]} " != *" $m "* ]] && BUILD_ARGS+=("-v" "$m") || true
}
if [ -n "$("$BIN/pip" config list 2>/dev/null)" ] && [ -z "${FOVGUARD_TORCH_INDEX_URL+x}" ]; then
  export FOVGUARD_TORCH_INDEX_URL=
  for f in /etc/pip.conf /etc/xdg/pip/pip.conf "$HOME/.pip/pip.conf" "$HOME/.config/pip/pip.conf" "${PIP_CONFIG_FILE:-}"; do
    [ -n "$f" ] && [ -f "$f" ] || continue
    case $f in "$HOME"/*) mount_ro "$f" "/root/${f#"$HOME"/}" ;; *) mount_ro "$f" ;; esac
  done
  # local files and folders the configuration names (pip config list: section.key='value')
  for v in $("$BIN/pip" config list 2>/dev/null \
             | sed -nE "s/^[^.]*\.(cert|client-cert|constraint|requirement|find-links|index-url|extra-index-url)='(.*)'$/\2/p"); do
    v=${v#file://}; v=${v%/}
    case $v in */simple) mount_ro "${v%/simple}" ;; /*) mount_ro "$v" ;; esac  # a local index: its files too
  done
  mount_ro /etc/ssl/certs/ca-certificates.crt
  log "torch and pip: this machine's pip configuration (${BUILD_ARGS[*]})"
fi

# --- 5. build the project's image through the compose file ---------------------------------------
PCP=("$PC" -p "$PROJECT")
"${PCP[@]}" down -v >/dev/null 2>&1 || true   # a previous run's containers and volumes
log "building $FOVGUARD_IMAGE from deploy/Dockerfile on $BASE (log: $OUT/build.log)"
"${PCP[@]}" --podman-build-args="${BUILD_ARGS[*]}" build model > "$OUT/build.log" 2>&1 \
  || { tail -25 "$OUT/build.log"; die "the image build failed (see $OUT/build.log)"; }
podman image exists "$FOVGUARD_IMAGE" || die "the build did not produce $FOVGUARD_IMAGE"
podman image prune -f --filter label=org.opencontainers.image.title=fovguard >/dev/null || true  # earlier builds' leftovers
log "image $FOVGUARD_IMAGE: $(podman image inspect --format '{{.Size}}' "$FOVGUARD_IMAGE" | awk '{printf "%.2f GB", $1/1e9}')"

# --- 6. the router image: pulled, else a stand-in ------------------------------------------------
ZENOH=${FOVGUARD_ZENOH_IMAGE:-eclipse/zenoh:1.10.0}
if podman image exists "$ZENOH" || timeout 300 podman pull -q "$ZENOH" >/dev/null 2>"$OUT/pull-zenoh.err"; then
  :
elif [[ $ZENOH != */*/* ]] && timeout 300 podman pull -q "docker.io/$ZENOH" >/dev/null 2>>"$OUT/pull-zenoh.err"; then
  ZENOH=docker.io/$ZENOH
else
  log "router image $ZENOH cannot be pulled; standing in: $STANDIN (the eclipse-zenoh wheel in $FOVGUARD_IMAGE)"
  ctx=$(mktemp -d)
  cat > "$ctx/Containerfile" <<EOF
FROM $FOVGUARD_IMAGE
# zenohd's interface: -c CONFIG; a Zenoh router opened by the eclipse-zenoh Python wheel.
ENTRYPOINT ["python3", "-c", "import signal, sys, threading, zenoh\nconf = zenoh.Config.from_file(sys.argv[sys.argv.index('-c', 1) + 1])\nstop = threading.Event()\nfor s in (signal.SIGTERM, signal.SIGINT): signal.signal(s, lambda *_: stop.set())\nsession = zenoh.open(conf)\nprint('zenoh router stand-in:', conf.get_json('mode'), conf.get_json('listen/endpoints'), flush=True)\nstop.wait()\nsession.close()"]
EOF
  podman build -q -t "$STANDIN" "$ctx" >/dev/null || die "could not build the router stand-in"
  rm -rf "$ctx"
  ZENOH=$STANDIN
fi
export FOVGUARD_ZENOH_IMAGE=$ZENOH
port=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
export FOVGUARD_ROUTER_PORT=127.0.0.1:$port   # the router's host port on loopback only

# --- 7. two `up`s of the compose file ---------------------------------------------------------------
cleanup() { "${PCP[@]}" down -v >/dev/null 2>&1 || true; }
trap cleanup EXIT
cname() { podman ps -a --filter "label=io.podman.compose.project=$PROJECT" \
            --filter "label=com.docker.compose.service=$1" --format '{{.Names}}' | head -1; }
for up in 1 2; do
  dir=$OUT/up$up
  rm -rf "$dir" && mkdir -p "$dir"
  log "up #$up: model ($FOVGUARD_DATASET_N images, $FOVGUARD_TRAIN_EPOCHS epoch), sim + 3 robots ($FOVGUARD_DURATION s, $FOVGUARD_CLOCK)"
  timeout 900 "${PCP[@]}" up -d --no-build > "$dir/up.log" 2>&1 || { tail -20 "$dir/up.log"; die "up #$up failed"; }
  for svc in sim robot0 robot1 robot2; do
    c=$(cname "$svc"); [ -n "$c" ] || die "up #$up: no container for $svc (see $dir/up.log)"
    timeout 600 podman wait "$c" >/dev/null || die "up #$up: $svc did not finish in 600 s"
  done
  for svc in "${SERVICES[@]}" router; do
    c=$(cname "$svc")
    podman logs "$c" > "$dir/$svc.log" 2>&1 || true
    [ "$svc" = router ] && continue
    code=$(podman inspect --format '{{.State.ExitCode}}' "$c")
    printf '%s\n' "$code" > "$dir/$svc.exit"
    [ "$code" = 0 ] || { tail -15 "$dir/$svc.log"; die "up #$up: $svc exited $code (log: $dir/$svc.log)"; }
  done
  podman cp "$(cname sim):/runs/compose" "$dir/runs" || die "up #$up: nothing under /runs/compose on the runs volume"
  "${PCP[@]}" down > "$dir/down.log" 2>&1 || die "down after up #$up failed"   # keeps the volumes
done

# --- 8. what the runs left ----------------------------------------------------------------------------
"$BIN/python" - "$OUT" <<'EOF' || die "output checks failed"
import json, os, subprocess, sys
from pathlib import Path

out = Path(sys.argv[1])
duration, rate = float(os.environ["FOVGUARD_DURATION"]), 30.0
last_json = lambda p: json.loads([l for l in p.read_text().splitlines() if l.startswith("{")][-1])
trained = 0
for up in (1, 2):
    d = out / f"up{up}"
    model = (d / "model.log").read_text()
    trained += model.count("model: training")
    sim = last_json(d / "sim.log")
    # the whole run, and on a loaded 2-core machine a few ticks whose commands came late (2 s each)
    assert sim["ticks"] == round(duration * rate) and sim["lockstep_timeouts"] <= 0.1 * sim["ticks"], (up, sim)
    for i in range(3):
        r = last_json(d / f"robot{i}.log")
        assert r["robot"] == i and r["steps"] >= 0.9 * sim["ticks"], (up, r)  # every robot stepped
    parts = [d / "runs" / n for n in ("sim.rrd", "robot_0.rrd", "robot_1.rrd", "robot_2.rrd")]
    for p in parts:  # the leader logs little (no camera); the followers' and the sim's parts hold the run
        assert p.is_file() and p.stat().st_size > (100 if p.name == "robot_0.rrd" else 50_000), \
            f"up {up}: Rerun part {p} missing or too small"
    merged = d / "run.rrd"
    res = subprocess.run([str(Path(sys.executable).parent / "rerun"), "rrd", "merge", *map(str, parts), "-o", str(merged)],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-500:]
    res = subprocess.run([str(Path(sys.executable).parent / "rerun"), "rrd", "verify", str(merged)],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-500:]
    print(f"up {up}: sim {sim['ticks']} ticks, robots "
          + ", ".join(str(last_json(d / f'robot{i}.log')['steps']) for i in range(3))
          + f" steps, {sim['lockstep_timeouts']} lockstep timeouts; {merged} {merged.stat().st_size // 1000} kB")
# podman-compose starts a dependency again with each dependent (podman run --requires): the model
# container's command then finds the model and reuses it; it must have trained exactly once.
starts = sum((out / f"up{up}" / "model.log").read_text().count("model: ") for up in (1, 2))
assert trained == 1, f"the model service trained {trained} times across two ups (expected once)"
assert "model: training" not in (out / "up2" / "model.log").read_text()
print(f"model service: trained once (up 1), {starts} model container runs in all, the others reused it")
EOF
log "PASS in $((SECONDS - t_start)) s (outputs: $OUT)"
