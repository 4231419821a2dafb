# The bridge network only: `docker compose up` reads this file after docker-compose.yml by itself;
# the host variant (-f docker-compose.yml -f deploy/compose.host.yml) leaves it out, since compose
# cannot remove a key that an earlier file set.
services:
  router:
    # The host reaches the router on its own loopback only: upaa status/kill --router tcp/127.0.0.1:7447
    ports:
      - "127.0.0.1:${UPAA_ROUTER_PORT:-7447}:7447"
