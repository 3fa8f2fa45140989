"""``visionmesh up``: the whole pipeline on one machine, no router, no docker.

Every child is a Zenoh peer that listens on its own loopback port and connects to all the
others, with multicast scouting off, so two ``up`` runs on one machine never see each other.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import shlex
import shutil
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Literal

import msgspec
import zenoh

from services.detector.layout import layout
from services.up.cameras import CameraPlan, cameras
from services.up.preflight import ChildSpec, Interrupted, Problems, run_checks
from services.up.run import Run, StopFlag
from services.up.settings import UpSettings
from services.up.status_line import display_for, route_logging
from services.up.supervisor import Child, Supervisor
from services.up.verdict import verdict as _verdict
from shared import registry
from shared.keys import Keys
from shared.procs import endpoint_is_free, free_port, usable_cpus
from shared.settings import (
    CAMERAS_ENTRY_ENV,
    ENV_PREFIX,
    UsageError,
    add_flags,
    check_file,
    load,
)
from shared.zsession import check_endpoint, closed_config

MODULES = registry.up_services("core")
"""The services ``--services`` chooses from, in pipeline order (shared/registry.py)."""


def detector_layout(flow: Literal["live", "lossless"], replicas: int, workers: int = 0) -> tuple[int, int]:
    """(workers, threads) per detector beside the rest of the pipeline: the detector's own
    layout rule (services/detector/layout.py, measured in bench/pipeline.py); ``workers``
    fixed by ``up --workers``, the threads follow from it."""
    return layout(flow, replicas, usable_cpus(), workers=workers, beside_pipeline=True)


def available(service: str) -> bool:
    return importlib.util.find_spec(MODULES[service]) is not None


def plan(
    s: UpSettings, state_dir: str = "", settings_file: str = "", stop: StopFlag | None = None
) -> tuple[list[Child], int, dict[str, int]]:
    """The children of this run, each with its settings checked and encoded, after every check
    (all problems in one UsageError, before anything starts). The checks run in a child
    (services/up/preflight.py), so that this process never loads a model or a codec."""
    problems = Problems()
    wanted = [name for name in MODULES if name in s.services and available(name)]
    unknown = set(s.services) - set(MODULES)
    if unknown:
        problems.append(f"unknown service {min(unknown)!r} (choose from {', '.join(MODULES)})")
    endpoint = problems.check(check_endpoint, s.ros2) if s.ros2 else None
    cams = _cameras(s, settings_file, endpoint, problems) if "camera" in wanted else []
    if s.motion and s.flow == "lossless":
        problems.append("--motion gates live detection; a lossless run infers every frame")
    by_id = {c.camera_id: c for c in cams}
    instances = _instances(s, wanted, list(by_id))
    ports = {inst: free_port() for inst in instances + ["up"]}
    children = [_child(inst, s, ports, by_id.get(inst), wanted, state_dir, settings_file) for inst in instances]
    for child in children:  # the tracker fuses every camera up starts: it waits for each at the start
        if _service_of(child) == "tracker" and by_id:
            child.argv += ["--fusion-cameras", ",".join(by_id)]
    if settings_file:
        problems.extend(problems.check(check_file, settings_file) or [])
    specs = [ChildSpec(_service_of(c), c.argv[4:], c.env) for c in children]
    handed = run_checks(s, tuple(MODULES), specs, [c.source for c in cams], problems, stop.is_set if stop else None)
    problems.raise_all()
    for child, settings in zip(children, handed):
        child.settings = settings
    return children, ports["up"], ports


def _cameras(s: UpSettings, settings_file: str, ros2_endpoint: str | None, problems: Problems) -> list[CameraPlan]:
    cams = cameras(s, settings_file, problems)
    # The bridge and a ros2: camera source both reach the robot there (docs/ros2.md).
    if ros2_endpoint and any(c.source.startswith("ros2:") for c in cams):
        from services.sources.ros2_topic import with_endpoint  # numpy: only for a ros2: source

        cams = [msgspec.structs.replace(c, source=with_endpoint(c.source, ros2_endpoint)) for c in cams]
    return cams


def _instances(s: UpSettings, wanted: list[str], camera_ids: list[str]) -> list[str]:
    """Every child's instance name: one per camera, per detector replica, per other service."""
    instances = []
    for name in wanted:
        if name == "detector":
            instances += [f"detector-{i}" for i in range(s.replicas)]
        else:
            instances += camera_ids if name == "camera" else [name]
    extras = {"ros2": bool(s.ros2), "foxglove": s.foxglove, "motion": s.motion}
    return instances + [name for name, on in extras.items() if on]


def _child(
    inst: str,
    s: UpSettings,
    ports: dict[str, int],
    cam: CameraPlan | None,
    wanted: list[str],
    state_dir: str,
    settings_file: str,
) -> Child:
    """Child ``inst``: its service, and the flags of its settings (which pre-flight parses once,
    with that service's own parser, into the settings object the child gets)."""
    service = "camera" if cam is not None else inst.split("-")[0]
    flags = ["--instance", inst, "--prefix", s.prefix, "--no-multicast-scouting"]
    flags += ["-l", f"tcp/127.0.0.1:{ports[inst]}", "--log-level", s.log_level]
    flags += ["--settings", settings_file] if settings_file else []
    flags += [] if s.shm else ["--no-shm"]
    flags += [arg for other, port in ports.items() if other != inst for arg in ("-e", f"tcp/127.0.0.1:{port}")]
    flags += SERVICE_FLAGS[service](s, cam)
    if state_dir and service in ("camera", "tracker"):
        flags += ["--state-dir", state_dir]
    if service == "camera" and s.flow == "lossless" and "tracker" in wanted:
        flags += ["--retire-on", "tracker"]
    # In a finite run the camera's and the monitor's clean exits end it; crashes still restart.
    finite = service in ("camera", "monitor") and not s.loop
    env = {CAMERAS_ENTRY_ENV: str(cam.entry)} if cam is not None and cam.entry is not None else {}
    return Child(name=inst, argv=[sys.executable, "-m", "services", service, *flags], restart=not finite, env=env)


def _service_of(child: Child) -> str:
    return child.argv[3]


def _split(text: str) -> list[str]:
    """A child's extra flags; unbalanced quotes are reported by check_up with the rest."""
    try:
        return shlex.split(text)
    except ValueError:
        return []


def _given(flag: str, value) -> list[str]:
    """``[flag, value]`` where a value is given (not None, 0 or empty), else nothing."""
    return [flag, str(value)] if value not in (None, "", 0) else []


def _camera_flags(s: UpSettings, cam: CameraPlan | None) -> list[str]:
    assert cam is not None
    flags = ["--camera-id", cam.camera_id, "--source", cam.source, "--flow", s.flow]
    flags += ["--loop" if s.loop else "--no-loop", *_given("--max-frames", s.max_frames)]
    flags += ["--fps", str(s.fps)] if s.fps is not None else []  # 0: as fast as possible
    flags += ["--no-consumer-timeout-s", str(s.no_consumer_timeout_s)] if s.flow == "lossless" else []
    return flags + _split(s.camera_args)


def _detector_flags(s: UpSettings, _cam: CameraPlan | None) -> list[str]:
    workers, threads = detector_layout(s.flow, s.replicas, s.workers)
    flags = ["--flow", s.flow, *_given("--model", s.model), *_given("--assets", s.assets)]
    flags += ["--workers", str(workers), "--threads", str(s.threads or threads)]
    flags += ["--score", str(s.score)] if s.score is not None else []
    flags += ["--motion-gate"] if s.motion else []
    flags += _given("--classes", ",".join(s.classes))
    return flags + _split(s.detector_args)


def _monitor_flags(s: UpSettings, _cam: CameraPlan | None) -> list[str]:
    # up prints its own status line; the monitor's table would interleave with it.
    flags = ["--http", s.http, "--no-dashboard", "--stats-log-s", "0"]
    flags += [*_given("--summary-json", s.summary_json), *_given("--events-log", s.events_log)]
    flags += ["--exit-at-end"] if not s.loop else []
    return flags + _split(s.monitor_args)


SERVICE_FLAGS: dict[str, Callable[[UpSettings, CameraPlan | None], list[str]]] = {
    "camera": _camera_flags,
    "detector": _detector_flags,
    # lossless: the tracker waits for every seq, and never drops tracks
    "tracker": lambda s, _cam: ["--flow", s.flow, *_split(s.tracker_args)],
    "motion": lambda s, _cam: _split(s.motion_args),
    "monitor": _monitor_flags,
    "ros2": lambda s, _cam: ["--robot", s.ros2, *_split(s.ros2_args)],
    "foxglove": lambda s, _cam: _split(s.foxglove_args),
}
"""What ``up``'s own settings set on each kind of child, then its ``--<service>-args``."""


REMOVED_MODE = (
    "--mode is not a flag of up: the flow is --flow live|lossless"
    " (-m/--mode is the Zenoh session mode of each service run alone)"
)


def add_arguments(parser) -> None:
    add_flags(parser, UpSettings)
    # --mode named the flow here until it was removed (#29); it is the Zenoh session mode of
    # every other command, so a left-over --mode gets one line saying so, not argparse's usage.
    parser.add_argument("-m", "--mode", dest="removed_mode", default=None, help=argparse.SUPPRESS)


def up_settings(args) -> UpSettings:
    """UpSettings from ``args``, the environment and the settings file."""
    if getattr(args, "removed_mode", None) is not None or f"{ENV_PREFIX}MODE" in os.environ:
        raise UsageError(REMOVED_MODE if args.removed_mode is not None else f"{ENV_PREFIX}MODE: {REMOVED_MODE}")
    return load(UpSettings, "up", args, check_file=False)  # the file is checked with the rest


def main(args) -> int:
    stop = StopFlag()  # first: a signal during the checks stops them too
    settings_file = getattr(args, "settings", None) or os.environ.get(ENV_PREFIX + "SETTINGS", "")
    s = up_settings(args)
    try:
        keys = Keys(s.prefix)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    # Lossless: the camera's position and the tracker's checkpoints live here for the run, so
    # that either one restarted after a crash carries on instead of starting again.
    state_dir = tempfile.mkdtemp(prefix="visionmesh-up-") if s.flow == "lossless" else ""
    try:
        return _run(s, keys, state_dir, settings_file, stop)
    except Interrupted:
        return 0
    finally:
        if state_dir:
            shutil.rmtree(state_dir, ignore_errors=True)


def _run(s: UpSettings, keys: Keys, state_dir: str, settings_file: str, stop: StopFlag) -> int:
    summary_path = s.summary_json or (str(Path(state_dir) / "summary.json") if state_dir else "")
    s = msgspec.structs.replace(s, summary_json=summary_path)
    s = _free_http(s)
    children, up_port, ports = plan(s, state_dir, settings_file, stop)
    sup = Supervisor(children, stuck_after_s=s.watchdog_s, startup_grace_s=s.startup_grace_s)
    # The launcher's own session is the door for outside tools: a peer that connects to it
    # learns the children's loopback endpoints by gossip and talks to them directly.
    listen = [f"tcp/127.0.0.1:{up_port}"] + ([s.listen] if s.listen and endpoint_is_free(s.listen) else [])
    conf = closed_config(listen=listen, connect=[f"tcp/127.0.0.1:{p}" for n, p in ports.items() if n != "up"])
    print(f"visionmesh up: connect your tools with -e {listen[-1]}", flush=True)
    display = None if s.quiet else display_for(sys.stdout)
    if display is not None and display.relays_output:
        route_logging(display)
        sup.output = display.log
    with zenoh.open(conf) as session:
        run = Run(session, keys, sup, stop, display, lambda camera_ids: _verdict(s, summary_path, camera_ids))
        if s.http and "monitor" in sup.children:
            print(f"visionmesh up: live page at http://{s.http}/", flush=True)
        return run.run()


def _free_http(s: UpSettings) -> UpSettings:
    """A taken HTTP port falls back to a free one, and says so."""
    if not s.http or "monitor" not in s.services or endpoint_is_free(s.http):
        return s
    host = s.http.rpartition(":")[0] or "127.0.0.1"
    moved = f"{host}:{free_port()}"
    print(f"visionmesh up: {s.http} is taken; the live page uses {moved} instead", file=sys.stderr)
    return msgspec.structs.replace(s, http=moved)
