# syntax=docker/dockerfile:1
# rig-gateway: build with the Rust toolchain, run from a small Debian image as a non-root
# user. From the repository's root:
#
#     docker build -f docker/Dockerfile -t rig-gateway .
#     docker compose -f docker/compose.yaml up        # with a zenohd router
#
# Real-time priority for the 500 Hz loop of a real rig: run with
#     --cap-add SYS_NICE --ulimit rtprio=99 --ulimit memlock=-1
# (compose.yaml sets these); without them the loop runs at normal priority and says so
# (`rig-gateway check-rt` tells what is missing).
#
# A V4L2 camera (`camera = "/dev/video0"`) is read through ffmpeg, which this image leaves
# out (~100 MB): add `RUN apt-get update && apt-get install -y --no-install-recommends ffmpeg`
# below and run with `--device /dev/video0`. MJPEG, RTSP and the synthetic camera need nothing.

FROM rust:1.88-bookworm AS build
WORKDIR /src
COPY . .
RUN ./docker/build.sh /out

FROM debian:bookworm-slim
RUN useradd --system --uid 10001 --user-group --home-dir /var/lib/rig-gateway \
        --shell /usr/sbin/nologin rig-gateway \
    && mkdir -p /var/lib/rig-gateway /etc/rig-gateway \
    && chown rig-gateway:rig-gateway /var/lib/rig-gateway
COPY --from=build /out/rig-gateway /usr/local/bin/rig-gateway
USER rig-gateway
# Inside the container the gateway listens on all its interfaces so that the port can be
# published; compose.yaml publishes it on the host's loopback only.
ENV RIG_GATEWAY_LISTEN=0.0.0.0:8080 \
    RIG_GATEWAY_DATA_DIR=/var/lib/rig-gateway \
    RIG_GATEWAY_LOG=info
VOLUME ["/var/lib/rig-gateway"]
EXPOSE 8080
HEALTHCHECK --interval=10s --timeout=3s --start-period=20s --retries=3 \
    CMD ["rig-gateway", "health", "--url", "http://127.0.0.1:8080"]
ENTRYPOINT ["rig-gateway"]
CMD ["serve"]
