# One image for every upaa process (router, robot, controller, supervisor, estimator).
# Build from the repository root: docker compose build (or docker build -f deploy/Dockerfile .).
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

# A fixed, unprivileged user. Real-time scheduling then comes from the container's rtprio ulimit
# (docker-compose.yml), not from root.
RUN groupadd --system --gid 10001 upaa \
 && useradd --system --uid 10001 --gid upaa --home-dir /home/upaa --create-home --shell /usr/sbin/nologin upaa

WORKDIR /opt/upaa
COPY pyproject.toml setup.py README.md ./
COPY upaa ./upaa
COPY common ./common
COPY services ./services
RUN pip install . && rm -rf /root/.cache

# Configuration and credentials are mounted at run time (never baked in):
#   deploy/config  -> /etc/upaa (read-only)
#   deploy/secrets -> /run/secrets/<name> (compose secrets)
USER upaa:upaa
WORKDIR /home/upaa
CMD ["upaa", "--help"]
