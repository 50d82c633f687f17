# fovguard runtime image: the simulator, robot and model processes (`fovguard sim`, `agent`, ...).
# Build from the repository root: docker build -f deploy/Dockerfile -t fovguard .
#
# Build arguments (defaults in brackets):
#   BASE_IMAGE       a Debian-based image with python3 (>= 3.11) and its venv module [python:3.11-slim]
#   TORCH_INDEX_URL  where the CPU torch wheel comes from [PyTorch's CPU index];
#                    empty: the ambient pip configuration (pip.conf, PIP_* variables) decides
#   TORCH_FIND_LINKS a folder visible to the build that holds the torch wheel (e.g. mounted with
#                    `podman build -v /opt/wheels:/opt/wheels:ro`); given, it wins over the index
ARG BASE_IMAGE=python:3.11-slim

# --- requirements: pyproject.toml's dependency list (its own file, so that the deps stage is
# rebuilt only when the list changes, not on any edit of pyproject.toml) -------------------------
FROM ${BASE_IMAGE} AS requirements
COPY pyproject.toml /tmp/
RUN python3 -c "import tomllib; print(*tomllib.load(open('/tmp/pyproject.toml', 'rb'))['project']['dependencies'], sep='\n')" \
      > /tmp/requirements.txt

# --- deps: a virtual environment with torch and the project's dependencies ----------------------
FROM ${BASE_IMAGE} AS deps
ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu
ARG TORCH_FIND_LINKS=
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
RUN python3 -m venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH
# CPU-only torch first, pinned like pyproject.toml (the dependencies then find it satisfied).
RUN set -eu; \
    if [ -n "$TORCH_FIND_LINKS" ]; then \
      pip install --no-index --find-links "$TORCH_FIND_LINKS" torch==2.13.0; \
    elif [ -n "$TORCH_INDEX_URL" ]; then \
      pip install --index-url "$TORCH_INDEX_URL" torch==2.13.0; \
    else \
      pip install torch==2.13.0; \
    fi; \
    python3 -c "import torch; assert not torch.version.cuda, 'a CUDA torch build: use the CPU wheel'"
# The dependencies alone, so that source edits do not invalidate this layer. Wheels only in
# practice (no stage has a compiler); what the runtime never loads is dropped.
COPY --from=requirements /tmp/requirements.txt /tmp/
RUN pip install --prefer-binary -r /tmp/requirements.txt \
 && cd /opt/venv/lib/python3*/site-packages \
 && rm -rf torch/include torch/test pybullet_data

# --- build: the project as a wheel --------------------------------------------------------------
FROM deps AS build
WORKDIR /src
COPY pyproject.toml README.md ./
COPY agents ./agents
COPY common ./common
COPY deploy ./deploy
COPY sim ./sim
RUN pip wheel --no-deps --wheel-dir /wheels .

# --- runtime: the base, two shared libraries, the environment, a non-root user ------------------
FROM ${BASE_IMAGE}
ENV PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PATH=/opt/venv/bin:$PATH
RUN apt-get update \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends libglib2.0-0 libgomp1 \
 && rm -rf /var/lib/apt/lists/* /var/cache/apt/archives/*.deb \
 && useradd --create-home --uid 1000 --user-group fovguard \
 && mkdir -p /models /runs /keys \
 && chown fovguard:fovguard /models /runs /keys
COPY --from=deps /opt/venv /opt/venv
COPY --from=build /wheels /tmp/wheels
RUN pip install --no-deps --no-index /tmp/wheels/*.whl \
 && rm -rf /tmp/wheels \
 && pip check
USER fovguard
WORKDIR /home/fovguard
RUN rerun analytics disable \
 && python3 -c "import fovguard.agents.core, fovguard.sim.world, fovguard.deploy.cli, torch, zenoh, pybullet, cv2, rerun" \
 && fovguard --help >/dev/null

# The bearing model, the runs' outputs and the run's keys go to /models, /runs and /keys: mount volumes
# there (a new named volume takes the directory's owner, the fovguard user); compose's `model` service
# fills /models, its `keys` service /keys.
LABEL org.opencontainers.image.title=fovguard
ENTRYPOINT ["fovguard"]
CMD ["--help"]
