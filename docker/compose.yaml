# The SIL as three services on the compose network, in real time, with the
# session written to ../logs. A ground station on the host (QGroundControl,
# MAVProxy on udp:0.0.0.0:14550) sees the autopilot; `qpsil push` /
# `qpsil params --to udp:127.0.0.1:14580` reach it through the published port.
#
#   docker compose -f docker/compose.yaml up --build
#
# Inside containers the processes bind 0.0.0.0 (the network is private to
# the compose project); on a bare machine qpsil binds 127.0.0.1 only.
name: qpsil
services:
  logger:
    build: { context: .., dockerfile: docker/Dockerfile }
    image: qpsil
    command: ["sil.logger", "--out", "/logs/compose/session.mcap",
              "--bind-sil", "udp:0.0.0.0:5611", "--bind-gcs", "udp:0.0.0.0:5612"]
    volumes: ["../logs:/logs"]
    stop_signal: SIGTERM
    stop_grace_period: 20s

  flight:
    image: qpsil
    depends_on: [logger]
    command: ["sil.flight", "--bind", "udp:0.0.0.0:5600", "--realtime", "--speed", "1",
              "--ic", "ground", "--timeout", "60"]
    stop_signal: SIGTERM

  autopilot:
    image: qpsil
    depends_on: [flight, logger]
    command: ["autopilot", "--sim", "udp:flight:5600", "--realtime",
              "--gcs-bind", "udp:0.0.0.0:14580",
              "--gcs-target", "udp:host.docker.internal:14550",
              "--tap-sil", "udp:logger:5611", "--tap-gcs", "udp:logger:5612",
              "--params", "/logs/compose/params.json"]
    extra_hosts: ["host.docker.internal:host-gateway"]
    ports: ["14580:14580/udp"]
    volumes: ["../logs:/logs"]
    stop_signal: SIGTERM
