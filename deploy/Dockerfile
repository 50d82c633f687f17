# fovguard runtime image: the simulator and robot processes (`fovguard sim`, `fovguard agent`).
# Build from the repository root: docker build -f deploy/Dockerfile -t fovguard .
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
RUN apt-get update \
 && apt-get install -y --no-install-recommends libglib2.0-0 libgomp1 \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /opt/fovguard
# CPU-only torch first, pinned like pyproject.toml, from PyTorch's CPU index (build time only).
RUN pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu
COPY pyproject.toml README.md ./
COPY agents ./agents
COPY common ./common
COPY deploy ./deploy
COPY sim ./sim
RUN pip install . && rerun analytics disable || true

# The bearing model lives on a shared volume, prepared by the compose `model` service.
VOLUME ["/models"]
ENTRYPOINT ["fovguard"]
CMD ["--help"]
