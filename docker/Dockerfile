# The grasp pipeline's image: the workspace's five binaries with the libtorch libraries they
# load (their rpath is $ORIGIN/../lib), the shipped models and configs, on the local base image
# of the build host's Debian release (scripts/docker_base.sh: debootstrap + docker import, as no
# registry is reachable). Built by scripts/docker_image.sh, which stages bin/, lib/, models/
# and configs/ as the context.
ARG BASE=grasp-base:bookworm
FROM ${BASE}
COPY lib/ /opt/grasp/lib/
COPY bin/ /opt/grasp/bin/
COPY models/ /opt/grasp/models/
COPY configs/ /opt/grasp/configs/
ENV PATH=/opt/grasp/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin
WORKDIR /opt/grasp
ENTRYPOINT ["/opt/grasp/bin/grasp"]
