# Three facesynth replicas behind HAProxy on one host.
#
#   docker compose -f docker/compose.yaml up --build -d     # from the repo root
#   curl -s localhost:8080/readyz
#   curl -s -H 'content-type: application/json' -d '{}' localhost:8080/v1/synthesize -o head.glb
#   docker compose -f docker/compose.yaml up -d --scale facesynth=5   # up to 10 (haproxy.cfg)
#   docker compose -f docker/compose.yaml down
#
# The bundle: by default the one baked into the image (/models/default.facesynth, root-owned,
# mode 0444). All replicas map the same image-layer file, so on one host they share its
# page-cache pages. To serve a bundle built outside the image instead, add the override
#   -f docker/compose.bundle-volume.yaml      (bind-mounts models/ read-only at /bundle)
#
# Sizing for a 2-core host: each replica gets 1 CPU; three replicas oversubscribe the cores
# on purpose (one can restart while two serve). The server's defaults follow the cpus
# limit (it reads the cgroup's CPU quota): one worker per CPU, 8 admitted requests per
# CPU. On a bigger host raise cpus alone; FACESYNTH_WORKERS and FACESYNTH_MAX_CONCURRENCY
# set in the calling shell override the defaults.

name: facesynth

x-facesynth-env: &facesynth-env
  - FACESYNTH_ADDR=0.0.0.0:8080
  - FACESYNTH_BUNDLE=/models/default.facesynth
  - FACESYNTH_LOG=json
  - FACESYNTH_REQUEST_TIMEOUT_MS=${FACESYNTH_REQUEST_TIMEOUT_MS:-10000}
  # after SIGTERM a replica serves on for 5 s with /readyz at 503, so HAProxy's checks
  # (every 2 s, down after 2 failures) take it out before its listener closes
  - FACESYNTH_SHUTDOWN_DELAY_MS=${FACESYNTH_SHUTDOWN_DELAY_MS:-5000}
  # passed through only when set in the calling shell (or docker/.env); set but empty, the
  # service refuses to start and names the variable
  - FACESYNTH_WORKERS
  - FACESYNTH_MAX_CONCURRENCY
  - FACESYNTH_CORS_ORIGINS
  - RUST_LOG

services:
  facesynth:
    image: ${FACESYNTH_IMAGE:-facesynth:dev}
    build:
      context: ..
      dockerfile: Dockerfile
    deploy:
      replicas: 3
      resources:
        limits:
          cpus: "1.0"
          # ~280 MB of the bundle are mapped and faulted in at start (every array's CRC-32
          # is checked), and those page-cache pages are charged to the container's memory
          # cgroup; the heap on top is small (RssAnon 23 MiB at most in the load test).
          # See docker/k8s/deployment.yaml.
          memory: 768M
        reservations:
          memory: 512M
    environment: *facesynth-env
    expose:
      - "8080"
    user: "10001:10001"
    read_only: true
    tmpfs:
      - /tmp:size=64m,mode=1777
    cap_drop:
      - ALL
    security_opt:
      - no-new-privileges:true
    healthcheck:
      test: ["CMD", "/usr/local/bin/facesynth-healthcheck", "/readyz"]
      interval: 5s
      timeout: 3s
      retries: 3
      start_period: 30s
    stop_signal: SIGTERM
    # the shutdown delay (5 s), then in-flight requests finish within
    # FACESYNTH_REQUEST_TIMEOUT_MS (10 s) + 5 s
    stop_grace_period: 25s
    restart: unless-stopped
    logging:
      driver: json-file
      options:
        max-size: 10m
        max-file: "3"

  lb:
    image: haproxy:3.0
    depends_on:
      facesynth:
        condition: service_healthy
    ports:
      - "${FACESYNTH_PORT:-8080}:8080"
    volumes:
      - type: bind
        source: ./haproxy.cfg
        target: /usr/local/etc/haproxy/haproxy.cfg
        read_only: true
    read_only: true
    tmpfs:
      - /tmp:size=8m
    cap_drop:
      - ALL
    security_opt:
      - no-new-privileges:true
    restart: unless-stopped
    logging:
      driver: json-file
      options:
        max-size: 10m
        max-file: "3"
