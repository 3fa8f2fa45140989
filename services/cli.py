"""The ``visionmesh`` command: one entry point, a subcommand per service and tool.

Subcommand modules are imported only when chosen, so ``visionmesh camera`` never pays for
onnxruntime and ``visionmesh --help`` is instant.
"""

from __future__ import annotations

import importlib
import sys
from dataclasses import dataclass

from shared.service import setup_logging
from shared.settings import UsageError, new_parser


@dataclass(frozen=True)
class Command:
    """A subcommand: its module, its one-line help, and the functions that make it up."""

    module: str
    help: str
    add_arguments: str = "add_arguments"
    """``add_arguments(parser)`` declares its flags."""
    run: str = "main"
    """``main(args) -> int`` runs it with the parsed flags."""


COMMANDS: dict[str, Command] = {
    "up": Command("services.up.launcher", "start the whole pipeline locally and supervise it"),
    "camera": Command("services.camera.service", "publish frames from a video, folder, webcam, stream or pattern"),
    "detector": Command("services.detector.service", "run a YOLO-family ONNX model on frames"),
    "tracker": Command("services.tracker.service", "track detections into objects and events"),
    "motion": Command("services.motion.service", "motion boxes per frame (for --motion-gate), classical filters"),
    "monitor": Command("services.monitor.service", "measure the pipeline: dashboard, web view, metrics"),
    "router": Command("services.router", "run a Zenoh router (stands in for zenohd)"),
    "ros2": Command("services.ros2.bridge", "publish detections, tracks and images as ROS 2 topics (rmw_zenoh)"),
    "detect": Command("services.detector.detect_cli", "one-shot detection on images, folders and videos", run="run"),
    "track-mot": Command("services.mot.track_mot", "run the tracker on a MOTChallenge detection file", run="run"),
    "list": Command("services.tools.topics", "list live services and active keys", "add_list_arguments", "list_main"),
    "echo": Command(
        "services.tools.topics", "print messages on a key as JSON or YAML", "add_echo_arguments", "echo_main"
    ),
    "hz": Command(
        "services.tools.topics", "measure rate, jitter, bandwidth and latency on a key", "add_hz_arguments", "hz_main"
    ),
    "stats": Command(
        "services.tools.topics", "query the monitor and print its table", "add_stats_arguments", "stats_main"
    ),
    "health": Command(
        "services.tools.topics", "exit 0 if a service is live (for healthchecks)", "add_health_arguments", "health_main"
    ),
    "info": Command(
        "services.tools.info", "a key's type, publishers and subscribers", "add_info_arguments", "info_main"
    ),
    "schema": Command("services.tools.schema", "print the JSON Schema of every message"),
    "record": Command("services.recorder.record", "record the pipeline to MCAP (ROS 2 and Foxglove ready)"),
    "play": Command("services.recorder.play", "republish a recording's messages as they were"),
    "foxglove": Command("services.recorder.live", "serve the pipeline live to Foxglove (WebSocket)"),
    "bench": Command("bench.__main__", "run the benchmark suite"),
}


def _top_parser():
    parser = new_parser("visionmesh", "visionmesh: a real-time perception pipeline over Zenoh.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, command in COMMANDS.items():
        sub.add_parser(name, help=command.help, add_help=False)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in ("-h", "--help"):
        _top_parser().print_help()
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    prog = f"visionmesh {name}"
    try:
        if name not in COMMANDS:
            raise UsageError(f"unknown command {name!r} (choose from {', '.join(COMMANDS)})")
        command = COMMANDS[name]
        module = importlib.import_module(command.module)
        parser = new_parser(prog, command.help)
        getattr(module, command.add_arguments)(parser)
        args = parser.parse_args(rest)
        setup_logging(getattr(args, "log_level", None) or "info")
        return int(getattr(module, command.run)(args) or 0)
    except UsageError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # `visionmesh echo ... | head`
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
