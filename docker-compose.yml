# upaa in containers. One image (deploy/Dockerfile) for the router and the four services, the same
# configuration files as `upaa up --secure` (deploy/config, mounted read-only), and this
# installation's credentials from deploy/secrets as compose secrets. Always secure: every service is a
# client of the router with its own identity. None ships: generate them first (`upaa secrets init`),
# and run the containers as yourself so they can read your 0600 files (UPAA_UID and UPAA_GID set to
# the output of `id -u` and `id -g`). `make compose` does both.
# Why each setting (endpoints, restart policies, real-time limits, credentials): docs/deployment.md.

x-upaa: &upaa
  image: upaa:dev
  build:
    context: .
    dockerfile: deploy/Dockerfile
  init: true
  # The owner of deploy/secrets (compose file secrets are bind mounts that keep the host's 0600 mode).
  user: "${UPAA_UID:-10001}:${UPAA_GID:-10001}"
  # Real-time limits (docs/deployment.md, "Real-time settings"); without them the services run unprioritised.
  cap_add:
    - SYS_NICE
  ulimits:
    rtprio: 99
    memlock: -1
  volumes:
    - ./deploy/config:/etc/upaa:ro
  environment:
    UPAA_ZENOH_DOCKER_HOSTS: router
    UPAA__ROBOT__ID: ${UPAA_ROBOT_ID:-r0}
  depends_on:
    router:
      condition: service_healthy

x-health: &health
  interval: 5s
  timeout: 5s
  retries: 3
  start_period: 60s

services:
  router:
    <<: *upaa
    depends_on: []
    environment:
      UPAA_ZENOH_DOCKER_HOSTS: router
    # The host reaches the router on its own loopback only: upaa status/kill --router tcp/127.0.0.1:7447
    ports:
      - "127.0.0.1:7447:7447"
    restart: unless-stopped
    command: ["upaa", "run", "router", "--listen", "tcp/router:7447", "--secure",
              "--users-file", "/run/secrets/zenoh_users", "--acl", "/etc/upaa/zenoh-acl.json5"]
    secrets: [zenoh_users, observer_password]
    healthcheck:
      <<: *health
      start_period: 20s
      test: ["CMD", "upaa", "status", "--router", "tcp/router:7447", "--robot", "${UPAA_ROBOT_ID:-r0}",
             "--service", "router", "--user", "observer", "--password-file", "/run/secrets/observer_password"]

  robot:
    <<: *upaa
    restart: "no"
    command: ["upaa", "run", "robot", "--connect", "tcp/router:7447", "--mode", "realtime",
              "--config", "/etc/upaa/upaa.toml",
              "--user", "robot", "--password-file", "/run/secrets/robot_password"]
    secrets: [robot_password]
    healthcheck:
      <<: *health
      test: ["CMD", "upaa", "status", "--router", "tcp/router:7447", "--robot", "${UPAA_ROBOT_ID:-r0}",
             "--service", "robot", "--user", "robot", "--password-file", "/run/secrets/robot_password"]

  controller:
    <<: *upaa
    restart: on-failure
    command: ["upaa", "run", "controller", "--connect", "tcp/router:7447", "--mode", "realtime",
              "--config", "/etc/upaa/upaa.toml",
              "--user", "controller", "--password-file", "/run/secrets/controller_password"]
    secrets: [controller_password]
    healthcheck:
      <<: *health
      test: ["CMD", "upaa", "status", "--router", "tcp/router:7447", "--robot", "${UPAA_ROBOT_ID:-r0}",
             "--service", "controller", "--user", "controller",
             "--password-file", "/run/secrets/controller_password"]

  supervisor:
    <<: *upaa
    restart: "no"
    command: ["upaa", "run", "supervisor", "--connect", "tcp/router:7447", "--mode", "realtime",
              "--config", "/etc/upaa/upaa.toml",
              "--user", "supervisor", "--password-file", "/run/secrets/supervisor_password"]
    secrets: [supervisor_password]
    healthcheck:
      <<: *health
      test: ["CMD", "upaa", "status", "--router", "tcp/router:7447", "--robot", "${UPAA_ROBOT_ID:-r0}",
             "--service", "supervisor", "--user", "supervisor",
             "--password-file", "/run/secrets/supervisor_password"]

  estimator:
    <<: *upaa
    restart: on-failure
    command: ["upaa", "run", "estimator", "--connect", "tcp/router:7447", "--mode", "realtime",
              "--config", "/etc/upaa/upaa.toml",
              "--user", "estimator", "--password-file", "/run/secrets/estimator_password"]
    secrets: [estimator_password]
    healthcheck:
      <<: *health
      test: ["CMD", "upaa", "status", "--router", "tcp/router:7447", "--robot", "${UPAA_ROBOT_ID:-r0}",
             "--service", "estimator", "--user", "estimator",
             "--password-file", "/run/secrets/estimator_password"]

# Generated per installation by `upaa secrets init` (deploy/secrets is git-ignored; docs/deployment.md).
# The operator's password is for `upaa kill/reset --user operator` from outside; no container needs it.
secrets:
  zenoh_users:
    file: ./deploy/secrets/users.txt
  observer_password:
    file: ./deploy/secrets/observer.password
  robot_password:
    file: ./deploy/secrets/robot.password
  controller_password:
    file: ./deploy/secrets/controller.password
  supervisor_password:
    file: ./deploy/secrets/supervisor.password
  estimator_password:
    file: ./deploy/secrets/estimator.password
