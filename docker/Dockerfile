# semslam daemon image. Build from the repository root:
#   docker build -f docker/Dockerfile -t semslam .
# Run with docker/compose.yaml (Zenoh router + semslam as a Zenoh client + SQLite volume; PostgreSQL profile).
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

# An unprivileged user owns the data directory; the daemon never runs as root.
RUN groupadd --system --gid 10001 semslam \
    && useradd --system --uid 10001 --gid semslam --home-dir /home/semslam --create-home semslam \
    && mkdir -p /data \
    && chown semslam:semslam /data

WORKDIR /app
# Only what the package needs (see docker/Dockerfile.dockerignore for what never enters the build context).
COPY pyproject.toml README.md ./
COPY semslam_core ./semslam_core
COPY storage ./storage
COPY api ./api
COPY service ./service
COPY simulator ./simulator
RUN pip install . && rm -rf /app/build /app/*.egg-info
COPY docker/healthcheck.py /app/healthcheck.py

USER semslam
WORKDIR /home/semslam
VOLUME ["/data"]

# Container defaults: map in the volume, HTTP on all interfaces of the container, Zenoh listening on the
# container's network (compose switches the daemon to client mode behind the router).
ENV SEMSLAM_STORAGE__DATABASE_URL=sqlite:////data/semslam.db \
    SEMSLAM_HTTP__HOST=0.0.0.0 \
    SEMSLAM_HTTP__PORT=8080 \
    SEMSLAM_ZENOH__LISTEN='["tcp/0.0.0.0:7447"]'
EXPOSE 7447 8080

# Healthy = the daemon answers the semslam/v1/stats Zenoh query.
HEALTHCHECK --interval=30s --timeout=10s --start-period=30s --retries=3 \
    CMD ["python", "/app/healthcheck.py", "--timeout", "5"]

ENTRYPOINT ["semslam"]
CMD ["-v", "serve"]
