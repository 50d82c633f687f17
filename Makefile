# fovguard: `make demo` and `make test` do all set-up on a fresh machine.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
OUT    ?= runs/demo
DATA   := data/oval-train
MODEL  := models/oval.pt

.PHONY: demo kinematic test test-all bench system-deps clean

# [cluster]: ray and optuna, which the campaigns' tests use (a local Ray instance on loopback); they add
# about 3.5 min and 400 MB to a first install here.
$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test,cluster]'
	touch $(STAMP)

# Debian tools some tests use: docker-compose (validates the compose file, no engine needed)
# and iproute2 (network namespaces). Installed when missing and we may; tests skip with a
# stated reason otherwise.
system-deps:
	@if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	  missing=""; \
	  command -v docker-compose >/dev/null || missing="$$missing docker-compose"; \
	  command -v ip >/dev/null || missing="$$missing iproute2"; \
	  if [ -n "$$missing" ]; then \
	    echo "installing$$missing"; \
	    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing >/dev/null) \
	      || echo "could not install$$missing; the tests that need it will skip"; \
	  fi; \
	fi

test: $(STAMP) system-deps
	$(BIN)/ruff check .
	$(BIN)/pytest -q

test-all: $(STAMP) system-deps
	$(BIN)/pytest -q -m ''

# The bearing MLP: 42,000 oval-track images (about half of those in view with a robot ahead of the
# leader, as in a chain), then 13 epochs of training, about 7.5 min on 2 cores. Both are made only
# when missing and reused afterwards.
$(DATA)/meta.json: | $(STAMP)
	$(BIN)/fovguard dataset --env oval --n 42000 --split train --seed 0 --out $(DATA) --force

$(MODEL): | $(DATA)/meta.json
	$(BIN)/fovguard train --data $(DATA) --out $(MODEL)

# The best model the project knows how to make: 112,000 oval images (the first 42,000 are the
# demo's), 8 epochs; about 16 min on 2 cores. Use it with --model models/oval-best.pt.
BEST_DATA  := data/oval-train-112k
BEST_MODEL := models/oval-best.pt

$(BEST_DATA)/meta.json: | $(STAMP)
	$(BIN)/fovguard dataset --env oval --n 112000 --split train --seed 0 --out $(BEST_DATA) --force

$(BEST_MODEL): | $(BEST_DATA)/meta.json
	$(BIN)/fovguard train --data $(BEST_DATA) --out $(BEST_MODEL) --epochs 8

.PHONY: model-best
model-best: $(BEST_MODEL)

# The three-robot chain: simulator + three robot processes over Zenoh, learned estimators, CBF,
# lockstep clock (reproducible whatever the machine's load).
demo: $(STAMP) $(MODEL)
	$(BIN)/fovguard launch --robots 3 --env oval --controller cbf --estimator learned \
	  --model $(MODEL) --lockstep --out $(OUT)
	@echo "demo outputs: $(OUT)/metrics.json, $(OUT)/pairs.png, $(OUT)/run.rrd (open with: $(BIN)/rerun $(OUT)/run.rrd)"

kinematic: $(STAMP)
	$(BIN)/fovguard kinematic --robots 3 --compare --out runs/kinematic
	@echo "outputs: runs/kinematic/metrics.json and runs/kinematic/pairs.png"

# docker-compose.yml itself, in containers: podman + podman-compose (installed when missing), a
# local Debian base image when python:3.11-slim cannot be pulled, the project's image, a router
# stand-in when eclipse/zenoh cannot be pulled; a quick model, then the chain, twice. About 1.5 min
# with the images cached, 5 from nothing. Outputs and logs: runs/compose-test/.
.PHONY: compose-test
compose-test: $(STAMP)
	BIN=$(BIN) deploy/compose_test.sh

bench: $(STAMP)
	$(BIN)/fovguard bench qp

clean:
	rm -rf runs .pytest_cache
