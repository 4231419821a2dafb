# The same services on the host's network, on loopback (no bridge network, no 172.x address):
#   docker compose -f docker-compose.yml -f deploy/compose.host.yml up
# The router listens on tcp/127.0.0.1 of the host, where every tool reaches it; multicast scouting
# stays off (services/shell/zenoh_config.py). UPAA_ROUTER=tcp/127.0.0.1:PORT picks another port.
x-host: &host
  network_mode: host
  environment:
    UPAA_ROUTER: ${UPAA_ROUTER:-tcp/127.0.0.1:7447}
    UPAA_ZENOH_DOCKER_HOSTS: ""  # loopback only: no container host names

services:
  router: *host
  robot: *host
  controller: *host
  supervisor: *host
  estimator: *host
