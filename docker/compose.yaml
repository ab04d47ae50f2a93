# SVA-Twin on one machine, from the image built by docker/Dockerfile. See docker/README.md.
#
#   docker compose -f docker/compose.yaml up --build -d node          # a node with its hub
#   docker compose -f docker/compose.yaml exec node svamaster status  # a master beside it
#   docker compose -f docker/compose.yaml --profile sim run --rm sim  # svasim, no bus
#   docker compose -f docker/compose.yaml --profile vcan up node-vcan master-vcan
#
# The hub relays raw CAN frames without authentication and listens on loopback only
# (svahub refuses other addresses), so it runs inside the node's container (the image's
# default command, sva-node-with-hub) and masters run in that container too (compose exec).
# No container borrows another's network namespace: a service restarted alone keeps
# working. The vcan variant uses the host's network (and so its SocketCAN vcan0).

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
  node:
    <<: *sva
    command: ["sva-node-with-hub", "--node-id", "0x20", "--test-mode"]
    volumes:
      - node-state:/var/lib/sva  # SVA_STATE_DIR: the parameters saved with 0x1010
    healthcheck:
      test: ["CMD", "python", "-c",
             "import socket; socket.create_connection(('127.0.0.1', 54701), 2).close()"]
      interval: 2s
      timeout: 3s
      retries: 15
    restart: on-failure

  # ---- profile "sim": svasim, the paper's scenario 1 with its report and figure ----------
  sim:
    <<: *sva
    profiles: ["sim"]
    command: ["svasim", "run", "paper-1", "--report", "paper-1.json", "--plot", "paper-1.png"]
    volumes:
      - sim-work:/home/sva/work  # the working directory: the report and the figure

  # ---- profile "vcan": the host's SocketCAN vcan0 instead of the hub --------------------
  node-vcan:
    <<: *sva
    profiles: ["vcan"]
    network_mode: host
    command: ["svanode", "--bus", "vcan0", "--node-id", "0x20", "--test-mode"]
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
    command: ["svamaster", "--bus", "vcan0", "--node-id", "0x20", "monitor"]
    # monitor first puts the node OPERATIONAL: retried until the node answers.
    restart: on-failure

# One parameter file belongs to one node process: a volume per node service.
volumes:
  node-state:
  node-vcan-state:
  sim-work:
