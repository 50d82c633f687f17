# Three-robot chain over a Zenoh router: `docker compose up` (or docker-compose up).
# Every fovguard process is a Zenoh client of the router (FOVGUARD_MODE / FOVGUARD_CONNECT);
# the bearing model is prepared once on the shared `models` volume by the `model` service.
x-fovguard: &fovguard
  image: fovguard:latest
  build:
    context: .
    dockerfile: deploy/Dockerfile
  environment: &env
    FOVGUARD_MODE: client
    FOVGUARD_CONNECT: tcp/router:7447
    FOVGUARD_RUN: compose
  volumes:
    - models:/models
    - ./runs:/runs
  depends_on:
    router:
      condition: service_started
    model:
      condition: service_completed_successfully

services:
  router:
    image: eclipse/zenoh:1.10.0
    command: ["-c", "/etc/zenoh/router.json5"]
    volumes:
      - ./deploy/zenoh/router.json5:/etc/zenoh/router.json5:ro
    ports:
      - "7447:7447"

  model:
    image: fovguard:latest
    build:
      context: .
      dockerfile: deploy/Dockerfile
    entrypoint: ["sh", "-c"]
    command:
      - >-
        test -s /models/oval.pt ||
        (fovguard dataset --env oval --n 28000 --split train --out /models/data/oval-train &&
        fovguard train --data /models/data/oval-train --out /models/oval.pt)
    volumes:
      - models:/models
    restart: "no"

  sim:
    <<: *fovguard
    command: ["sim", "--robots", "3", "--env", "oval", "--rerun", "/runs/compose/sim.rrd"]

  robot0:
    <<: *fovguard
    command: ["agent", "--id", "0", "--rerun", "/runs/compose/robot_0.rrd"]

  robot1:
    <<: *fovguard
    command: ["agent", "--id", "1", "--leader", "0", "--controller", "cbf", "--estimator", "learned",
              "--model", "/models/oval.pt", "--rerun", "/runs/compose/robot_1.rrd"]

  robot2:
    <<: *fovguard
    command: ["agent", "--id", "2", "--leader", "1", "--controller", "cbf", "--estimator", "learned",
              "--model", "/models/oval.pt", "--rerun", "/runs/compose/robot_2.rrd"]

volumes:
  models: {}
