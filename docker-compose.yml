# docker compose up: the whole pipeline on the demo video, live page on http://localhost:8080
# Every service connects to the router at tcp/zenoh:7447 with multicast scouting off
# (multicast does not cross container networks). See docs/deploy.md.
# No top-level `name:`: Debian's docker-compose 1.29 rejects it; use -p or COMPOSE_PROJECT_NAME.

x-service: &service
  image: visionmesh:0.1.0
  build: .
  restart: unless-stopped
  init: true
  # Frames travel through Zenoh shared memory between containers on one host: that needs one
  # IPC namespace and /dev/shm (with ipc: host, the host's; shm_size applies only to a private one).
  ipc: host
  depends_on: [zenoh]
  volumes:
    # The image holds the sha256-checked assets in /assets (a named volume starts as a copy);
    # ASSETS_DIR=/abs/path mounts your own models/ and videos/ there instead.
    - ${ASSETS_DIR:-assets}:/assets:ro
  environment: &environment
    VISIONMESH_CONNECT: tcp/zenoh:7447
    VISIONMESH_ZENOH_MODE: peer
    VISIONMESH_MULTICAST_SCOUTING: "false"
    VISIONMESH_PREFIX: ${VISIONMESH_PREFIX:-vm}
    VISIONMESH_LOG_LEVEL: ${LOG_LEVEL:-info}

x-healthcheck: &healthcheck
  interval: 10s
  timeout: 5s
  retries: 3
  start_period: 30s

services:
  zenoh:
    image: eclipse/zenoh:1.10.2   # the same release as the eclipse-zenoh Python package
    restart: unless-stopped
    init: true
    command: ["--rest-http-port", "8000"]
    ports:
      - "7447:7447"   # host tools: visionmesh list -e tcp/127.0.0.1:7447
      - "8000:8000"   # REST plugin: curl http://localhost:8000/@/local/router

  camera:
    <<: *service
    command: ["camera"]
    environment:
      <<: *environment
      VISIONMESH_CAMERA_ID: ${CAMERA_ID:-cam0}
      VISIONMESH_SOURCE: ${SOURCE:-demo}
      VISIONMESH_FLOW: ${FLOW:-live}
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "visionmesh", "health", "camera", "${CAMERA_ID:-cam0}"]

  detector:
    <<: *service
    command: ["detector"]
    environment:
      <<: *environment
      VISIONMESH_FLOW: ${FLOW:-live}
      VISIONMESH_MODEL: ${MODEL:-}
      VISIONMESH_THREADS: ${DETECTOR_THREADS:-0}   # 0: auto (the container's cores)
      VISIONMESH_WORKERS: ${DETECTOR_WORKERS:-0}   # 0: auto (lossless: one per core; live: 1)
    deploy:
      replicas: ${DETECTOR_REPLICAS:-1}   # or: docker compose up --scale detector=3
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "visionmesh", "health", "detector"]

  tracker:
    <<: *service
    command: ["tracker"]
    environment:
      <<: *environment
      VISIONMESH_FLOW: ${FLOW:-live}
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "visionmesh", "health", "tracker"]

  monitor:
    <<: *service
    command: ["monitor"]
    environment:
      <<: *environment
      VISIONMESH_HTTP: 0.0.0.0:8080
      VISIONMESH_EVENTS_LOG: /var/lib/visionmesh/events/events.jsonl
    ports:
      - "8080:8080"
    volumes:
      - events:/var/lib/visionmesh/events
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "visionmesh", "health", "monitor"]

  # docker compose --profile webcam up: a USB camera as well (add --scale camera=0 for it alone)
  camera-webcam:
    <<: *service
    profiles: [webcam]
    command: ["camera"]
    devices:
      - /dev/video0:/dev/video0
    group_add: [video]   # the image's user is not root
    environment:
      <<: *environment
      VISIONMESH_CAMERA_ID: ${WEBCAM_ID:-webcam}
      VISIONMESH_SOURCE: /dev/video0
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "visionmesh", "health", "camera", "${WEBCAM_ID:-webcam}"]

  # RTSP_URL=rtsp://host/stream docker compose --profile rtsp up
  camera-rtsp:
    <<: *service
    profiles: [rtsp]
    command: ["camera"]
    environment:
      <<: *environment
      VISIONMESH_CAMERA_ID: ${RTSP_ID:-rtsp}
      VISIONMESH_SOURCE: ${RTSP_URL:-rtsp://localhost:8554/stream}
    healthcheck:
      <<: *healthcheck
      test: ["CMD", "visionmesh", "health", "camera", "${RTSP_ID:-rtsp}"]

volumes:
  assets:
  events:
