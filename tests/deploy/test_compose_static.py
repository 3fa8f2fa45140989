"""docker-compose.yml and the Dockerfile, checked without a Docker engine.

The compose tool (Debian's docker-compose) validates the file against its compose-spec schema;
the rest checks what the schema cannot: that each environment variable is a real setting of the
service it is given to, with a valid value, and the wiring the issue asks for.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import importlib.util
import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml

from shared.settings import ENV_PREFIX, CommonSettings, load
from tests.deploy import (
    COMPOSE_FILE,
    DOCKERFILE,
    REPO,
    environment,
    image_env,
    load_compose,
    mounts,
    services,
)
from tests.deploy.compose_project import OFFLINE_FILE

SETTINGS = {
    "camera": ("services.camera.service", "CameraSettings"),
    "detector": ("services.detector.service", "DetectorSettings"),
    "tracker": ("services.tracker.service", "TrackerSettings"),
    "monitor": ("services.monitor.service", "MonitorSettings"),
    "motion": ("services.motion.service", "MotionSettings"),
    "ros2": ("services.ros2.bridge", "Ros2Settings"),
}
PROFILES = ("webcam", "rtsp", "rest", "motion", "ros2")
ROUTERS = ("zenoh", "zenoh-rest")  # the official router image, not ours
# `visionmesh health` knows these; motion and ros2 have no healthcheck (their tokens are not its).
HEALTH_CHECKED = ("camera", "detector", "tracker", "monitor")
# Read by shared/assets.py and shared/settings.py in every process, whatever the service.
PROCESS_WIDE = {"VISIONMESH_ASSETS", "VISIONMESH_CACHE", "VISIONMESH_SETTINGS"}


def settings_class(command: str):
    module, name = SETTINGS[command]
    return getattr(importlib.import_module(module), name)


def _clean_env() -> dict[str, str]:
    # The compose file's variables must come from its defaults, not from this machine.
    return {k: v for k, v in os.environ.items() if k in ("PATH", "HOME", "LANG", "LC_ALL", "TMPDIR")}


def _schema_from_package() -> Path | None:
    """compose-spec schema shipped inside the PyPI docker-compose package, if installed."""
    spec = importlib.util.find_spec("compose")
    if spec is None or not spec.submodule_search_locations:
        return None
    path = Path(next(iter(spec.submodule_search_locations))) / "config" / "compose_spec.json"
    return path if path.is_file() else None


def test_compose_file_is_valid():
    tool = shutil.which("docker-compose")
    if tool:
        version = subprocess.run([tool, "version", "--short"], check=False, capture_output=True, text=True, timeout=60)
        for profiles in ((), PROFILES):
            argv = [tool, "-f", str(COMPOSE_FILE)] + [a for p in profiles for a in ("--profile", p)]
            done = subprocess.run(
                argv + ["config", "-q"],
                check=False,
                capture_output=True,
                text=True,
                env=_clean_env(),
                cwd=REPO,
                timeout=60,
            )
            print(
                f"docker-compose {' '.join(argv[3:] + ['config', '-q'])}: exit {done.returncode}"
                f" (docker-compose {version.stdout.strip()})"
            )
            assert done.returncode == 0, done.stderr
        return
    schema_path = _schema_from_package()
    if schema_path is None or importlib.util.find_spec("jsonschema") is None:
        pytest.skip(
            "no compose validator: docker-compose is not on PATH (apt-get install docker-compose,"
            " as .ci/run does) and no installed package ships the compose-spec JSON schema"
        )
    import jsonschema

    schema = json.loads(schema_path.read_text())
    validator = jsonschema.validators.validator_for(schema)(schema)
    document = load_compose()
    for svc in document["services"].values():  # compose casts this interpolated value; so do we
        if str(svc.get("deploy", {}).get("replicas", "")).isdigit():
            svc["deploy"]["replicas"] = int(svc["deploy"]["replicas"])
    errors = [f"{'/'.join(map(str, e.path))}: {e.message}" for e in validator.iter_errors(document)]
    print(f"validated against {schema_path}")
    assert not errors, "\n".join(errors)


def test_every_environment_variable_is_a_valid_setting_of_its_service():
    """A misspelt VISIONMESH_ name would be ignored silently at run time; here it fails."""
    checked = 0
    for name, svc in services(load_compose(), PROFILES).items():
        if name in ROUTERS:
            continue
        command = svc["command"][0]
        cls = settings_class(command)
        env = {**image_env(), **environment(svc)}
        fields = {ENV_PREFIX + f.upper() for f in cls.__struct_fields__} | PROCESS_WIDE
        unknown = sorted(k for k in env if k.startswith(ENV_PREFIX) and k not in fields)
        assert not unknown, f"{name}: {unknown} are not settings of visionmesh {command}"
        load(cls, command, env=env)  # raises UsageError on a bad value
        checked += 1
        _parse_command(svc["command"])  # its flags are the real ones of that command
        if command not in HEALTH_CHECKED:
            assert "healthcheck" not in svc, name
            continue
        health = svc["healthcheck"]["test"]
        assert health[:4] == ["CMD", "visionmesh", "health", command], (name, health)
        load(CommonSettings, "tools", env=env)  # the healthcheck runs with the same environment
    print(f"{checked} services: every VISIONMESH_* variable is a setting with a valid value")


def _parse_command(command: list[str]) -> None:
    """Parse a service's command line as `visionmesh` would (exit 2 on an unknown flag)."""
    from services.cli import COMMANDS
    from shared.settings import new_parser

    name, *rest = command
    command = COMMANDS[name]
    parser = new_parser(f"visionmesh {name}", "")
    getattr(importlib.import_module(command.module), command.add_arguments)(parser)
    parser.parse_args(rest)


def test_compose_wiring():
    compose = load_compose()
    all_services = services(compose, PROFILES)
    zenoh = all_services["zenoh"]
    package = importlib.metadata.version("eclipse-zenoh")
    assert zenoh["image"] == f"eclipse/zenoh:{package}", "router image and Python package must match"
    assert "--no-multicast-scouting" in zenoh["command"]
    for name, svc in all_services.items():
        assert svc.get("restart") == "unless-stopped" and svc.get("init") is True, name
        if name in ROUTERS:
            continue
        env = environment(svc)
        assert env["VISIONMESH_CONNECT"] == "tcp/zenoh:7447", name
        assert env["VISIONMESH_MULTICAST_SCOUTING"] == "false", name
        assert svc.get("ipc") == "host" or "shm_size" in svc, f"{name}: no shared-memory setting"
        assert "zenoh" in svc.get("depends_on", []), name
    assert "replicas" in all_services["detector"]["deploy"]
    assert load_compose({"DETECTOR_REPLICAS": "3"})["services"]["detector"]["deploy"]["replicas"] == "3"
    monitor = all_services["monitor"]
    assert environment(monitor)["VISIONMESH_HTTP"] == "0.0.0.0:8080"
    log_dir = str(Path(environment(monitor)["VISIONMESH_EVENTS_LOG"]).parent)
    assert ("events", log_dir) in mounts(monitor), "the events log must be on the events volume"
    assert all_services["camera-webcam"]["profiles"] == ["webcam"]
    assert "/dev/video0:/dev/video0" in all_services["camera-webcam"]["devices"]
    assert all_services["camera-rtsp"]["profiles"] == ["rtsp"]
    assert environment(all_services["camera-rtsp"])["VISIONMESH_SOURCE"].startswith("rtsp://")
    assert set(compose["volumes"]) >= {"assets", "events"}
    assert all_services["motion"]["profiles"] == ["motion"] and all_services["motion"]["command"] == ["motion"]
    ros2 = all_services["ros2"]
    assert ros2["profiles"] == ["ros2"]
    assert ros2["command"] == ["ros2", "-e", "tcp/zenoh:7447", "-e", "tcp/host.docker.internal:7447"]
    assert "host.docker.internal:host-gateway" in ros2["extra_hosts"]
    print(f"router eclipse/zenoh:{package}; services {sorted(all_services)}")


def _published(compose: dict, profiles=PROFILES) -> dict[str, list[str]]:
    return {
        name: [str(p) for p in svc.get("ports") or []]
        for name, svc in services(compose, profiles).items()
        if svc.get("ports")
    }


def test_ports_are_published_on_loopback_and_rest_only_with_its_profile():
    """Closed by default: what `docker compose up` publishes, and what BIND_ADDRESS changes."""
    assert _published(load_compose()) == {
        "zenoh": ["127.0.0.1:7447:7447"],
        "monitor": ["127.0.0.1:8080:8080"],
        "zenoh-rest": ["127.0.0.1:8000:8000"],
    }
    assert "zenoh-rest" not in _published(load_compose(), profiles=())  # a bare `up` has no REST
    compose = load_compose()
    assert not any("rest" in arg for arg in compose["services"]["zenoh"]["command"])
    assert compose["services"]["zenoh-rest"]["profiles"] == ["rest"]
    assert "--rest-http-port" in compose["services"]["zenoh-rest"]["command"]
    opened = _published(load_compose({"BIND_ADDRESS": "0.0.0.0", "ZENOH_PORT": "7448", "HTTP_PORT": "80"}))
    assert opened["zenoh"] == ["0.0.0.0:7448:7447"] and opened["monitor"] == ["0.0.0.0:80:8080"]
    for name, ports in _published(load_compose()).items():
        assert all(p.count(":") == 2 and p.startswith("127.0.0.1:") for p in ports), (name, ports)


def test_offline_override_replaces_the_router_and_repeats_no_port():
    override = yaml.safe_load(OFFLINE_FILE.read_text())
    assert not any("ports" in svc for svc in override["services"].values()), "compose appends port lists"
    router = override["services"]["zenoh"]
    assert router["image"] == load_compose()["services"]["camera"]["image"]
    assert router["command"][:3] == ["router", "-l", "tcp/[::]:7447"]
    _parse_command(router["command"])
    assert router["healthcheck"]["test"][:4] == ["CMD", "visionmesh", "health", "router"]
    assert "eclipse/zenoh" in COMPOSE_FILE.read_text(), "the real file keeps the official router"


def test_dockerfile_one_image_non_root_assets_in_the_mounted_folder():
    text = DOCKERFILE.read_text()
    lines = [line.strip() for line in text.splitlines() if line.strip() and not line.lstrip().startswith("#")]
    assert lines[:2] == ["ARG BASE_IMAGE=python:3.11-slim", "FROM ${BASE_IMAGE}"]
    assert "USER 10001:10001" in lines, "a fixed uid, the one docs/security.md names"
    users = [line.split()[1] for line in lines if line.startswith("USER ")]
    assert users and users[-1] not in ("root", "0"), "the services must not run as root"
    assert 'ENTRYPOINT ["visionmesh"]' in lines
    # Dependencies are installed before the code is copied in, so code changes rebuild fast.
    first_code_copy = next(i for i, line in enumerate(lines) if line.startswith("COPY services"))
    first_install = next(i for i, line in enumerate(lines) if 'pip install ".[all]"' in line)
    assert first_install < first_code_copy  # every stage's extra: the one image runs them all
    assets_dir = image_env()["VISIONMESH_ASSETS"]
    camera = load_compose()["services"]["camera"]
    assert ("assets", assets_dir) in mounts(camera), "the assets volume must be where the image looks"
    assert "VISIONMESH_CACHE=" + assets_dir in text, "build-time fetch must fill the same folder"
