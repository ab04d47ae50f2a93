# SVA-Twin on one machine: a CAN hub, one actuator node and a master, from the image built
# by docker/Dockerfile. See docker/README.md.
#
#   docker compose -f docker/compose.yaml up --build                     # hub variant
#   docker compose -f docker/compose.yaml --profile vcan up node-vcan master-vcan
#
# The hub relays raw CAN frames without authentication and listens on loopback only
# (svahub refuses other addresses), so the node and the master join the hub container's
# network namespace (network_mode "service:hub"): everything stays on 127.0.0.1 and no port
# is published. The vcan variant uses the host's network (and so its SocketCAN vcan0).

name: sva

x-sva: &sva
  image: sva-twin:latest
  build:
    context: ..
    dockerfile: docker/Dockerfile
  init: true
  stop_signal: SIGTERM
  stop_grace_period: 10s

services:
  hub:
    <<: *sva
    entrypoint: ["svahub"]
    command: ["--host", "127.0.0.1", "--port", "54701"]
    healthcheck:
      test: ["CMD", "python", "-c",
             "import socket; socket.create_connection(('127.0.0.1', 54701), 2).close()"]
      interval: 2s
      timeout: 3s
      retries: 15

  node:
    <<: *sva
    network_mode: "service:hub"
    depends_on:
      hub:
        condition: service_healthy
    command: ["--bus", "ws://127.0.0.1:54701/", "--node-id", "0x20", "--test-mode"]
    volumes:
      - node-state:/var/lib/sva  # SVA_STATE_DIR: the parameters saved with 0x1010
    restart: on-failure

  master:
    <<: *sva
    network_mode: "service:hub"
    depends_on:
      hub:
        condition: service_healthy
      node:
        condition: service_started
    entrypoint: ["svamaster"]
    command: ["--bus", "ws://127.0.0.1:54701/", "--node-id", "0x20", "monitor"]
    # monitor first puts the node OPERATIONAL: retried until the node answers.
    restart: on-failure

  # ---- profile "vcan": the host's SocketCAN vcan0 instead of the hub --------------------
  node-vcan:
    <<: *sva
    profiles: ["vcan"]
    network_mode: host
    command: ["--bus", "vcan0", "--node-id", "0x20", "--test-mode"]
    volumes:
      - node-vcan-state:/var/lib/sva
    restart: on-failure

  master-vcan:
    <<: *sva
    profiles: ["vcan"]
    network_mode: host
    depends_on:
      node-vcan:
        condition: service_started
    entrypoint: ["svamaster"]
    command: ["--bus", "vcan0", "--node-id", "0x20", "monitor"]
    restart: on-failure

# One parameter file belongs to one node process: a volume per node service.
volumes:
  node-state:
  node-vcan-state:
