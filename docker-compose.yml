# docker compose up: the whole pipeline on the demo video, live page on http://localhost:8080
# Every service connects to the router at tcp/zenoh:7447 with multicast scouting off.
name: visionmesh

x-service: &service
  image: visionmesh:0.1.0
  build: .
  restart: unless-stopped
  init: true
  ipc: host            # Zenoh shared memory for frames between containers on one host
  depends_on: [zenoh]
  volumes:
    - assets:/assets:ro
  environment: &environment
    VISIONMESH_CONNECT: tcp/zenoh:7447
    VISIONMESH_ZENOH_MODE: peer
    VISIONMESH_MULTICAST_SCOUTING: "false"
    VISIONMESH_PREFIX: ${VISIONMESH_PREFIX:-vm}
    VISIONMESH_LOG_LEVEL: info

services:
  zenoh:
    image: eclipse/zenoh:1.10.2
    restart: unless-stopped
    init: true
    command: ["--rest-http-port", "8000"]
    ports:
      - "7447:7447"
      - "8000:8000"

  camera:
    <<: *service
    command: ["camera"]
    environment:
      <<: *environment
      VISIONMESH_CAMERA_ID: ${CAMERA_ID:-cam0}
      VISIONMESH_SOURCE: ${SOURCE:-demo}
      VISIONMESH_FLOW: ${FLOW:-live}
    healthcheck:
      test: ["CMD", "visionmesh", "health", "camera"]
      interval: 10s
      timeout: 5s
      retries: 3

  detector:
    <<: *service
    command: ["detector"]
    environment:
      <<: *environment
      VISIONMESH_FLOW: ${FLOW:-live}
      VISIONMESH_THREADS: ${DETECTOR_THREADS:-2}
    deploy:
      replicas: ${DETECTOR_REPLICAS:-1}
    healthcheck:
      test: ["CMD", "visionmesh", "health", "detector"]
      interval: 10s
      timeout: 5s
      retries: 3

  tracker:
    <<: *service
    command: ["tracker"]
    environment:
      <<: *environment
      VISIONMESH_FLOW: ${FLOW:-live}
    healthcheck:
      test: ["CMD", "visionmesh", "health", "tracker"]
      interval: 10s
      timeout: 5s
      retries: 3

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
      - assets:/assets:ro
      - events:/var/lib/visionmesh/events
    healthcheck:
      test: ["CMD", "visionmesh", "health", "monitor"]
      interval: 10s
      timeout: 5s
      retries: 3

  # docker compose --profile webcam up: a USB camera instead of the demo video
  camera-webcam:
    <<: *service
    profiles: [webcam]
    command: ["camera"]
    devices:
      - /dev/video0:/dev/video0
    environment:
      <<: *environment
      VISIONMESH_CAMERA_ID: webcam
      VISIONMESH_SOURCE: /dev/video0

  # RTSP_URL=rtsp://host/stream docker compose --profile rtsp up
  camera-rtsp:
    <<: *service
    profiles: [rtsp]
    command: ["camera"]
    environment:
      <<: *environment
      VISIONMESH_CAMERA_ID: rtsp
      VISIONMESH_SOURCE: ${RTSP_URL:-rtsp://localhost:8554/stream}

volumes:
  assets:
  events:
