# upaa in containers. One image (deploy/Dockerfile) for the router, the four services and the one-shot
# `secrets` service; the same configuration files as `upaa up --secure` (deploy/config, mounted
# read-only). Always secure: every service is a client of the router with its own identity, and the
# credentials are this installation's own: on first use the `secrets` service generates them into the
# named volume `secrets`, which every other service mounts read-only and which `down` keeps (`down -v`
# deletes it; the next `up` makes new ones).
#   docker compose up                                              bridge network (+ docker-compose.override.yml)
#   docker compose -f docker-compose.yml -f deploy/compose.host.yml up   the host's network, on loopback
#   ... -f deploy/compose.rt.yml                                   real-time limits, where the daemon grants them
#   ... -f deploy/compose.rt-cgroup.yml                            or real-time CPU time per container (dockerd --cpu-rt-runtime)
# Why each setting (endpoints, restart policies, real-time limits, credentials): docs/deployment.md.

x-upaa: &upaa
  image: upaa:dev
  build:
    context: .
    dockerfile: deploy/Dockerfile
    network: host  # pip reaches the package index the way the host does
    args:
      BASE_IMAGE: ${UPAA_BASE_IMAGE:-python:3.11-slim}
  init: true
  volumes:
    - ./deploy/config:/etc/upaa:ro
    - secrets:/var/lib/upaa/secrets:ro
  environment:
    # The router's address, for every command and healthcheck (`upaa ... --connect/--router/--listen`).
    UPAA_ROUTER: ${UPAA_ROUTER:-tcp/router:7447}
    UPAA_ZENOH_DOCKER_HOSTS: router
    UPAA__ROBOT__ID: ${UPAA_ROBOT_ID:-r0}
    UPAA_HEALTH_FILE: /tmp/upaa.health
  depends_on:
    secrets:
      condition: service_completed_successfully
    router:
      condition: service_healthy

# Healthy while the process touches its health file (every second once it has joined and the router
# still shows its token: services/shell/health.py). A shell `find` costs nothing next to the 500 Hz
# loop; `upaa status` in every container every 5 s took about a quarter of a core (docs/deployment.md).
x-health: &health
  test: ["CMD-SHELL", "test -n \"$$(find \"$$UPAA_HEALTH_FILE\" -newermt '-5 seconds' 2>/dev/null)\""]
  interval: 5s
  timeout: 5s
  retries: 3
  start_period: 60s

services:
  # One-shot: this installation's credentials, made on first use and kept after (--if-missing).
  secrets:
    <<: *upaa
    depends_on: {}
    environment: {}
    network_mode: none
    restart: "no"
    volumes:
      - secrets:/var/lib/upaa/secrets
    command: ["upaa", "secrets", "init", "--if-missing", "--dir", "/var/lib/upaa/secrets"]

  router:
    <<: *upaa
    depends_on:
      secrets:
        condition: service_completed_successfully
    environment:
      UPAA_ROUTER: ${UPAA_ROUTER:-tcp/router:7447}
      UPAA_ZENOH_DOCKER_HOSTS: router
      UPAA_HEALTH_FILE: /tmp/upaa.health
    restart: unless-stopped
    command: ["upaa", "run", "router", "--secure", "--users-file", "/var/lib/upaa/secrets/users.txt",
              "--acl", "/etc/upaa/zenoh-acl.json5"]
    healthcheck:
      <<: *health
      start_period: 20s

  robot:
    <<: *upaa
    restart: "no"
    command: ["upaa", "run", "robot", "--mode", "realtime", "--config", "/etc/upaa/upaa.toml",
              "--user", "robot", "--password-file", "/var/lib/upaa/secrets/robot.password"]
    healthcheck:
      <<: *health

  controller:
    <<: *upaa
    restart: on-failure
    command: ["upaa", "run", "controller", "--mode", "realtime", "--config", "/etc/upaa/upaa.toml",
              "--user", "controller", "--password-file", "/var/lib/upaa/secrets/controller.password"]
    healthcheck:
      <<: *health

  supervisor:
    <<: *upaa
    restart: "no"
    command: ["upaa", "run", "supervisor", "--mode", "realtime", "--config", "/etc/upaa/upaa.toml",
              "--user", "supervisor", "--password-file", "/var/lib/upaa/secrets/supervisor.password"]
    healthcheck:
      <<: *health

  estimator:
    <<: *upaa
    restart: on-failure
    command: ["upaa", "run", "estimator", "--mode", "realtime", "--config", "/etc/upaa/upaa.toml",
              "--user", "estimator", "--password-file", "/var/lib/upaa/secrets/estimator.password"]
    healthcheck:
      <<: *health

volumes:
  # users.txt and one <identity>.password each, 0600, owned by the image's user (docs/deployment.md).
  secrets: {}
