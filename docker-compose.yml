# A zenoh cell as containers on a private network: a head (the router, camera-ingest,
# preprocess, swarm-orchestrator), scorer containers (one service, scaled) and a camera
# container (camera 1, replaying /data). The image is self-contained (scripts/docker_image.sh);
# only data and output are mounted, so GRASP_DATA and GRASP_OUT must be absolute paths.
#   bash scripts/docker_image.sh
#   GRASP_DATA=$PWD/datasets GRASP_OUT=$PWD/out/compose docker-compose up -d --scale scorer=2
#   docker-compose exec head grasp run --config configs/compose.toml --cameras 1 --dataset /data --out /out/run
#   docker-compose up -d --scale scorer=4      # more scorers, also during a job
#   docker-compose exec head grasp status --config configs/compose.toml   # members and work
#   docker-compose down
# The same file deploys on Docker Swarm (docs/deploy.md):
#   docker stack deploy -c docker-compose.yml grasp
# tests/compose.rs and tests/swarm.rs run both for real and check the grasps against `grasp eval`.
version: "3.8"

x-grasp: &grasp
  image: grasp-pipeline:local
  environment:
    RUST_LOG: info
  volumes:
    - ${GRASP_DATA:-/srv/grasp/data}:/data:ro
    - ${GRASP_OUT:-/srv/grasp/out}:/out
  networks: [cell]
  stop_grace_period: 10s

# Health: `grasp status --expect ROLE --here` reads the cell's member list (it joins nothing)
# and fails unless this container's members are up.
x-health: &health
  interval: 10s
  timeout: 10s
  retries: 3
  start_period: 60s

services:
  head:
    <<: *grasp
    command: ["up", "--config", "configs/compose.toml", "--role", "head", "--scorers", "0"]
    healthcheck:
      <<: *health
      # Through its own router on loopback: Swarm publishes `head` by DNS only once healthy.
      test: ["CMD", "grasp", "status", "--config", "configs/compose.toml", "--connect", "tcp/127.0.0.1:7447", "--here",
             "--expect", "camera-ingest", "--expect", "preprocess", "--expect", "swarm-orchestrator"]
    deploy:
      # Swarm: `head` resolves to the head task's own address. Through a virtual IP the
      # members' zenoh links depend on IPVS, which not every kernel offers.
      endpoint_mode: dnsrr
  # Scorers are one service: `--scale scorer=N` (compose) or `docker service scale
  # grasp_scorer=N` (Swarm). Each container's scorer id starts with its hostname, so replicas
  # never share one.
  scorer:
    <<: *grasp
    command: ["up", "--config", "configs/compose.toml", "--role", "scorers", "--scorers", "1"]
    healthcheck:
      <<: *health
      test: ["CMD", "grasp", "status", "--config", "configs/compose.toml", "--here", "--expect", "cnn-scorer"]
    deploy:
      replicas: 2
  # Cameras have fixed ids (a job names the cameras it wants), so each camera is a service of
  # its own: add camera2 with `--camera 2` and its own `--source`.
  camera:
    <<: *grasp
    command: ["up", "--config", "configs/compose.toml", "--role", "camera", "--camera", "1", "--source", "/data"]
    healthcheck:
      <<: *health
      test: ["CMD", "grasp", "status", "--config", "configs/compose.toml", "--here", "--expect", "camera-ingest"]

networks:
  cell:
    # Private: the cell's containers reach each other and nothing outside.
    internal: true
