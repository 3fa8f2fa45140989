"""``visionmesh up``'s settings: the flags of the whole pipeline on one machine."""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec
from msgspec import Meta


class UpSettings(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    source: Annotated[
        list[str] | str,
        Meta(
            description="camera source (see 'visionmesh camera --help'); 'demo': the demo"
            " video; repeat for several cameras (cam0, cam1...; or [[cameras]] in --settings)"
        ),
    ] = "demo"
    model: Annotated[str, Meta(description="ONNX model; default: YOLOX-Nano from the asset cache")] = ""
    assets: Annotated[str, Meta(description="assets folder (models/, videos/) used instead of the download cache")] = ""
    flow: Annotated[
        Literal["live", "lossless"], Meta(description="live (newest frame wins) or lossless (every frame, once)")
    ] = "live"
    loop: Annotated[bool, Meta(description="start the source again at its end (--no-loop: the run ends with it)")] = (
        True
    )
    fps: Annotated[
        float | None, Meta(description="camera rate (default: the source's own; lossless: as fast as possible)")
    ] = None
    camera_id: Annotated[str, Meta(description="camera id (several sources: cam0, cam1...)")] = "cam0"
    max_frames: Annotated[int, Meta(description="each camera stops after this many frames (0: no limit)", ge=0)] = 0
    classes: Annotated[list[str], Meta(description="detectors keep only these class names (comma-separated)")] = []
    shm: Annotated[bool, Meta(description="Zenoh shared memory between the children")] = True
    replicas: Annotated[int, Meta(description="detector processes sharing the work", ge=1, le=16)] = 1
    threads: Annotated[
        int,
        Meta(
            description=(
                "onnxruntime intra-op threads per detector worker (0: live, one core fewer than the host"
                " has; lossless, 1)"
            ),
            ge=0,
            le=256,
        ),
    ] = 0
    workers: Annotated[
        int,
        Meta(
            description=(
                "frames each detector works on at once (0: live 1; lossless, the host's cores shared among"
                " the replicas)"
            ),
            ge=0,
            le=64,
        ),
    ] = 0
    score: Annotated[float | None, Meta(description="detector score threshold")] = None
    http: Annotated[str, Meta(description="monitor web address HOST:PORT ('' to turn it off)")] = "127.0.0.1:8080"
    summary_json: Annotated[str, Meta(description="write the end-of-run summary here (finite runs)")] = ""
    events_log: Annotated[str, Meta(description="monitor's JSON Lines events log ('' for none)")] = ""
    prefix: Annotated[str, Meta(description="key-expression prefix")] = "vm"
    services: Annotated[list[str], Meta(description="which services to start")] = msgspec.field(
        default_factory=lambda: ["camera", "detector", "tracker", "monitor"]
    )
    camera_args: Annotated[str, Meta(description="extra flags for the camera, e.g. '--resize 640x360'")] = ""
    detector_args: Annotated[str, Meta(description="extra flags for each detector")] = ""
    tracker_args: Annotated[str, Meta(description="extra flags for the tracker")] = ""
    monitor_args: Annotated[str, Meta(description="extra flags for the monitor")] = ""
    ros2: Annotated[
        str,
        Meta(
            description="a ROS 2 robot's Zenoh router (rmw_zenohd), e.g. tcp/ROBOT:7447: starts the ros2"
            " bridge, and a ros2: camera source connects there"
        ),
    ] = ""
    ros2_args: Annotated[str, Meta(description="extra flags for the ros2 bridge, e.g. '--distro humble'")] = ""
    listen: Annotated[
        str,
        Meta(
            description="where your own tools and scripts connect (-e) to reach the pipeline;"
            " a free port is used instead if this one is taken"
        ),
    ] = "tcp/127.0.0.1:7447"
    motion: Annotated[
        bool, Meta(description="start the motion stage and gate the detectors with it (--motion-gate; live)")
    ] = False
    motion_args: Annotated[
        str, Meta(description="extra flags for the motion stage, e.g. '--filters gray,blur:5,canny:50:150'")
    ] = ""
    watchdog_s: Annotated[
        float,
        Meta(
            description=(
                "restart a child whose heartbeat stops, or whose work does not advance while work waits, for this long"
            ),
            gt=0,
        ),
    ] = 10.0
    startup_grace_s: Annotated[
        float,
        Meta(
            description="leave a starting child this long to send its first heartbeat (model load, engine build)", gt=0
        ),
    ] = 120.0
    no_consumer_timeout_s: Annotated[
        float, Meta(description="lossless: stop (exit 1) when no detector takes frames for this long", gt=0)
    ] = 60.0
    foxglove: Annotated[
        bool,
        Meta(
            description=(
                "also serve the pipeline live to Foxglove ('visionmesh foxglove', ws://127.0.0.1:8765; see"
                " docs/recording.md)"
            )
        ),
    ] = False
    foxglove_args: Annotated[str, Meta(description="extra flags for 'visionmesh foxglove', e.g. '--port 8766'")] = ""
    quiet: Annotated[bool, Meta(description="no status line")] = False
    log_level: Annotated[
        Literal["debug", "info", "warning", "error"], Meta(description="log level of the children")
    ] = "info"
