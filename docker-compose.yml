# A local cell as containers: the same four service binaries `grasp up` starts, sharing the
# host's IPC namespace and /dev/shm so iceoryx2 zero-copy shared memory works across them.
# Build the image with the workspace binaries and libtorch first (see README); no Docker
# engine runs on the development machines, so this file is checked statically by the tests
# (tests/cli.rs) and not run there.
#
#   docker compose up --scale cnn-scorer=3      # a cell with three scorers
#   docker compose run --rm grasp run --dataset /data/cornell-sample

x-service: &service
  image: grasp-pipeline:latest
  ipc: host
  pid: host
  volumes:
    - /dev/shm:/dev/shm
    - /tmp/iceoryx2:/tmp/iceoryx2
    - ./configs:/app/configs:ro
    - ./models:/app/models:ro
  working_dir: /app
  restart: on-failure
  environment:
    RUST_LOG: info

services:
  camera-ingest:
    <<: *service
    command: ["camera-ingest", "--config", "configs/local.toml"]
    volumes:
      - /dev/shm:/dev/shm
      - /tmp/iceoryx2:/tmp/iceoryx2
      - ./configs:/app/configs:ro
      - ${GRASP_DATASETS:-../shared/datasets}:/data:ro

  preprocess:
    <<: *service
    command: ["preprocess", "--config", "configs/local.toml"]

  swarm-orchestrator:
    <<: *service
    command: ["swarm-orchestrator", "--config", "configs/local.toml"]
    volumes:
      - /dev/shm:/dev/shm
      - /tmp/iceoryx2:/tmp/iceoryx2
      - ./configs:/app/configs:ro
      - ./runs:/app/runs

  cnn-scorer:
    <<: *service
    # Each replica takes its process id as scorer id; scale with --scale cnn-scorer=N.
    command: ["cnn-scorer", "--config", "configs/local.toml", "--model", "models/graspnet-default.gnet", "--threads", "1"]

  grasp:
    <<: *service
    profiles: ["cli"]
    entrypoint: ["grasp"]
    restart: "no"
    volumes:
      - /dev/shm:/dev/shm
      - /tmp/iceoryx2:/tmp/iceoryx2
      - ./configs:/app/configs:ro
      - ./models:/app/models:ro
      - ./runs:/app/runs
      - ${GRASP_DATASETS:-../shared/datasets}:/data:ro
