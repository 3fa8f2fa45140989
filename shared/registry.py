"""The pipeline as data: every ``visionmesh`` command, the service it runs, its settings class
and the docker compose services that run it, in one list.

The CLI (``services.cli.COMMANDS``), ``up`` (``services.up.launcher.MODULES``, which children it
starts), pre-flight (which settings class checks a child), the settings file's tables
(``shared.settings.TABLES``) and the docs generator (``services.tools.docgen``) all read this
list; ``tests/up/test_registry.py`` checks it against the packages and docker-compose.yml.

Modules are named, not imported: ``visionmesh camera`` never pays for onnxruntime, and ``up``
(a supervisor) imports none of its children.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Literal

COMMON = "shared.settings:CommonSettings"


@dataclass(frozen=True)
class Entry:
    """One ``visionmesh`` command."""

    name: str
    """The command (``visionmesh <name>``), and its table in the settings file."""
    module: str
    help: str
    settings: str = ""
    """``module:Class`` of its settings Struct ("" for a command with none); a bare ``Class``
    lives in ``module``."""
    add_arguments: str = "add_arguments"
    """``add_arguments(parser)`` declares its flags."""
    run: str = "main"
    """``main(args) -> int`` runs it with the parsed flags."""
    up: Literal["", "core", "extra"] = ""
    """Started by ``up``: ``core`` ones are chosen with ``--services``, ``extra`` ones by a flag
    of their own (``--ros2``, ``--foxglove``, ``--motion``)."""
    compose: tuple[str, ...] = ()
    """The docker-compose.yml services whose command is this one."""

    @property
    def settings_ref(self) -> tuple[str, str]:
        """(module, class name) of its settings Struct."""
        module, _, cls = self.settings.rpartition(":")
        return (module or self.module, cls)


_TOPICS = "services.tools.topics"

ENTRIES: tuple[Entry, ...] = (
    Entry(
        "up",
        "services.up.launcher",
        "start the whole pipeline locally and supervise it",
        "services.up.settings:UpSettings",
    ),
    Entry(
        "camera",
        "services.camera.service",
        "publish frames from a video, folder, webcam, stream or pattern",
        "CameraSettings",
        up="core",
        compose=("camera", "camera-webcam", "camera-rtsp"),
    ),
    Entry(
        "detector",
        "services.detector.service",
        "run a YOLO-family ONNX model on frames",
        "DetectorSettings",
        up="core",
        compose=("detector",),
    ),
    Entry(
        "tracker",
        "services.tracker.service",
        "track detections into objects and events",
        "TrackerSettings",
        up="core",
        compose=("tracker",),
    ),
    Entry(
        "motion",
        "services.motion.service",
        "motion boxes per frame (for --motion-gate), classical filters",
        "MotionSettings",
        up="extra",
        compose=("motion",),
    ),
    Entry(
        "monitor",
        "services.monitor.service",
        "measure the pipeline: dashboard, web view, metrics",
        "MonitorSettings",
        up="core",
        compose=("monitor",),
    ),
    Entry("router", "services.router", "run a Zenoh router (stands in for zenohd)", COMMON),
    Entry(
        "ros2",
        "services.ros2.bridge",
        "publish detections, tracks and images as ROS 2 topics (rmw_zenoh)",
        "Ros2Settings",
        up="extra",
        compose=("ros2",),
    ),
    Entry("detect", "services.detector.detect_cli", "one-shot detection on images, folders and videos", run="run"),
    Entry(
        "track",
        "services.track.cli",
        "detect and track sources in one process, like yolo track (the pipeline's model and tracker, no Zenoh)",
        run="run",
    ),
    Entry("calibrate", "services.zones.calibrate", "a plain camera's ground plane from point pairs", run="run"),
    Entry("track-mot", "services.mot.track_mot", "run the tracker on a MOTChallenge detection file", run="run"),
    Entry("list", _TOPICS, "list live services and active keys", COMMON, "add_list_arguments", "list_main"),
    Entry("echo", _TOPICS, "print messages on a key as JSON or YAML", COMMON, "add_echo_arguments", "echo_main"),
    Entry("hz", _TOPICS, "measure rate, jitter, bandwidth and latency on a key", COMMON, "add_hz_arguments", "hz_main"),
    Entry("stats", _TOPICS, "query the monitor and print its table", COMMON, "add_stats_arguments", "stats_main"),
    Entry(
        "health",
        _TOPICS,
        "exit 0 if a service is live (for healthchecks)",
        COMMON,
        "add_health_arguments",
        "health_main",
    ),
    Entry(
        "info",
        "services.tools.info",
        "a key's type, publishers and subscribers",
        COMMON,
        "add_info_arguments",
        "info_main",
    ),
    Entry("schema", "services.tools.schema", "print the JSON Schema of every message"),
    Entry(
        "record",
        "services.recorder.record",
        "record the pipeline to MCAP (ROS 2 and Foxglove ready)",
        "RecordSettings",
    ),
    Entry("play", "services.recorder.play", "republish a recording's messages as they were", "PlaySettings"),
    Entry(
        "foxglove",
        "services.recorder.live",
        "serve the pipeline live to Foxglove (WebSocket)",
        "FoxgloveSettings",
        up="extra",
    ),
    Entry(
        "mqtt",
        "services.mqtt.service",
        "publish events and counts to an MQTT broker in Frigate's topic layout",
        "MqttSettings",
    ),
    Entry("bench", "bench.__main__", "run the benchmark suite"),
)

BY_NAME: dict[str, Entry] = {e.name: e for e in ENTRIES}

TOOLS_TABLE = "tools"
"""The settings table of the topic tools (list, echo, hz, stats, health, info): one for all."""
CAMERAS_TABLE = "cameras"
"""``[[cameras]]``: an array of camera tables, one camera of ``up`` per entry."""


def tables() -> dict[str, tuple[str, str]]:
    """The settings file's tables: each command with settings of its own, ``[[cameras]]``
    beside ``[camera]``, and ``[tools]`` for the topic tools, which share CommonSettings."""
    out: dict[str, tuple[str, str]] = {}
    for e in ENTRIES:
        if not e.settings or (e.settings == COMMON and e.name != "router"):
            continue
        out[e.name] = e.settings_ref
        if e.name == "camera":
            out[CAMERAS_TABLE] = e.settings_ref
    out[TOOLS_TABLE] = BY_NAME["list"].settings_ref
    return out


def up_services(kind: Literal["core", "extra"]) -> dict[str, str]:
    """The services ``up`` starts, of ``kind``, and their modules, in pipeline order."""
    return {e.name: e.module for e in ENTRIES if e.up == kind}


def settings_class(table: str) -> type:
    """The settings Struct of ``table`` (a command), imported now."""
    module, name = tables()[table]
    return getattr(importlib.import_module(module), name)
