# The grasp pipeline's image: the workspace's five binaries, the shipped models and configs on
# the local base image (scripts/docker_base.sh: debootstrap + docker import, as no registry is
# reachable). libtorch is not copied in: its site-packages folder (torch and the nvidia
# libraries it links) is mounted read-only from the set-up cache at the path the binaries were
# linked against (docker-compose.yml), so the image stays small.
# Built by scripts/docker_image.sh, which stages bin/, models/ and configs/ as the context.
FROM grasp-base:bookworm
COPY bin/ /opt/grasp/bin/
COPY models/ /opt/grasp/models/
COPY configs/ /opt/grasp/configs/
ENV PATH=/opt/grasp/bin
WORKDIR /opt/grasp
ENTRYPOINT ["/opt/grasp/bin/grasp"]
