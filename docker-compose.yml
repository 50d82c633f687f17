# Three-robot chain over a Zenoh router: `docker compose up` (or docker-compose / podman-compose up).
# Every fovguard process is a Zenoh client of the router (FOVGUARD_MODE / FOVGUARD_CONNECT);
# the bearing model is prepared once on the shared `models` volume by the `model` service, and
# the Rerun parts land on the `runs` volume (under /runs/compose). Every link is mutual
# TLS with access control: the one-shot `keys` service makes the run's identities and the router's
# config (fovguard keys) on the `keys` volume once; docs/security.md.
#
# Variables (defaults after `:-`); an air-gapped site points the images at its own registry:
#   FOVGUARD_IMAGE, FOVGUARD_ZENOH_IMAGE    the project's image and the router's
#   FOVGUARD_BASE_IMAGE, FOVGUARD_TORCH_INDEX_URL, FOVGUARD_TORCH_FIND_LINKS   build arguments
#                                           (deploy/Dockerfile; an empty index URL: pip's own config)
#   FOVGUARD_ROUTER_PORT                    host port of the router ([address:]port)
#   FOVGUARD_DATASET_N, FOVGUARD_TRAIN_EPOCHS   the model service's dataset size and epochs
#   FOVGUARD_DURATION, FOVGUARD_CLOCK       simulated seconds (70: the stage schedule), realtime|lockstep
#   FOVGUARD_RUNS                           the runs volume, or a host folder (./runs) to bind instead
x-build: &build
  context: .
  dockerfile: deploy/Dockerfile
  args:
    BASE_IMAGE: ${FOVGUARD_BASE_IMAGE:-python:3.11-slim}
    TORCH_INDEX_URL: ${FOVGUARD_TORCH_INDEX_URL-https://download.pytorch.org/whl/cpu}
    TORCH_FIND_LINKS: ${FOVGUARD_TORCH_FIND_LINKS:-}

x-fovguard: &fovguard
  image: ${FOVGUARD_IMAGE:-fovguard:latest}
  build: *build
  environment: &env
    FOVGUARD_MODE: client
    FOVGUARD_CONNECT: tls/router:7447
    FOVGUARD_RUN: compose
    FOVGUARD_KEYS: /keys
  volumes:
    - models:/models
    - ${FOVGUARD_RUNS:-runs}:/runs
    - keys:/keys:ro
  depends_on:
    keys:
      condition: service_completed_successfully
    router:
      condition: service_started
    model:
      condition: service_completed_successfully

services:
  keys:
    image: ${FOVGUARD_IMAGE:-fovguard:latest}
    build: *build
    entrypoint: ["sh", "-c"]
    command:
      - >-
        if test -s /keys/router.json5; then echo "keys: reusing /keys"; else
        fovguard keys --robots 3 --run compose --out /keys; fi
    volumes:
      - keys:/keys
    restart: "no"

  router:
    image: ${FOVGUARD_ZENOH_IMAGE:-eclipse/zenoh:1.10.0}
    command: ["-c", "/keys/router.json5"]
    volumes:
      - keys:/keys:ro
    depends_on:
      keys:
        condition: service_completed_successfully
    ports:
      - "${FOVGUARD_ROUTER_PORT:-7447}:7447"

  model:
    image: ${FOVGUARD_IMAGE:-fovguard:latest}
    build: *build
    entrypoint: ["sh", "-c"]
    command:
      - >-
        if test -s /models/oval.pt; then echo "model: reusing /models/oval.pt"; else
        echo "model: training /models/oval.pt" &&
        fovguard dataset --env oval --n ${FOVGUARD_DATASET_N:-42000} --split train --force --out /models/data/oval-train &&
        fovguard train --data /models/data/oval-train --epochs ${FOVGUARD_TRAIN_EPOCHS:-13} --out /models/oval.pt; fi
    volumes:
      - models:/models
    restart: "no"

  sim:
    <<: *fovguard
    command: ["sim", "--robots", "3", "--env", "oval", "--duration", "${FOVGUARD_DURATION:-70}",
              "--set", "runtime.clock=${FOVGUARD_CLOCK:-realtime}", "--rerun", "/runs/compose/sim.rrd"]

  robot0:
    <<: *fovguard
    command: ["agent", "--id", "0", "--set", "runtime.clock=${FOVGUARD_CLOCK:-realtime}",
              "--rerun", "/runs/compose/robot_0.rrd"]

  robot1:
    <<: *fovguard
    command: ["agent", "--id", "1", "--controller", "cbf", "--estimator", "learned",
              "--model", "/models/oval.pt", "--set", "runtime.clock=${FOVGUARD_CLOCK:-realtime}",
              "--rerun", "/runs/compose/robot_1.rrd"]

  robot2:
    <<: *fovguard
    command: ["agent", "--id", "2", "--controller", "cbf", "--estimator", "learned",
              "--model", "/models/oval.pt", "--set", "runtime.clock=${FOVGUARD_CLOCK:-realtime}",
              "--rerun", "/runs/compose/robot_2.rrd"]

volumes:
  keys: {}
  models: {}
  runs: {}
