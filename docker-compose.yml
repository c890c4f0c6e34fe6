# A zenoh cell as containers on a private network: a head (the router, camera-ingest,
# preprocess, swarm-orchestrator), two scorer containers and a camera container (camera 1,
# replaying /data). Set up, and what the variables are:
#   bash scripts/docker_image.sh                      # base image (debootstrap) + grasp-pipeline:local
#   export GRASP_TORCH_SITE=$(cd .libtorch/.. && pwd -P)  # torch and its nvidia libraries, mounted
#                                                        # read-only at the same path
#   GRASP_DATA=DIR GRASP_OUT=OUT docker compose up -d
#   docker compose exec head grasp run --config configs/compose.toml --cameras 1 --dataset /data --out /out/run --json /out/run.json
#   docker compose down
# tests/compose.rs does exactly this, stops a scorer container mid-run, and checks the grasps
# against `grasp eval`.

x-grasp: &grasp
  image: grasp-pipeline:local
  environment:
    RUST_LOG: info
  volumes:
    - ${GRASP_TORCH_SITE:?set GRASP_TORCH_SITE to the site-packages folder of the set-up cache (see above)}:${GRASP_TORCH_SITE}:ro
    - ${GRASP_DATA:-./datasets}:/data:ro
    - ${GRASP_OUT:-./out/compose}:/out
  networks: [cell]

services:
  head:
    <<: *grasp
    command: ["up", "--config", "configs/compose.toml", "--role", "head", "--scorers", "0"]
  scorer1:
    <<: *grasp
    command: ["up", "--config", "configs/compose.toml", "--role", "scorers", "--scorers", "1"]
  scorer2:
    <<: *grasp
    command: ["up", "--config", "configs/compose.toml", "--role", "scorers", "--scorers", "1"]
  camera:
    <<: *grasp
    command: ["up", "--config", "configs/compose.toml", "--role", "camera", "--camera", "1", "--source", "/data"]

networks:
  cell:
    # Private: the cell's containers reach each other and nothing outside.
    internal: true
