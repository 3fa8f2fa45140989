"""Everything ``visionmesh up`` checks before any child starts, all reported at once.

Each check appends one line per problem: the settings file, every asset (a checksum mismatch
named with both hashes), every source, the model, and each child's own flags parsed by that
service's own parser and settings. Streams and webcams are not opened here: a single-client
stream would be taken by the probe, and one offline at start is retried by its camera.
"""

from __future__ import annotations

import importlib
import os

from services.up.checks import check_up
from shared import assets
from shared.settings import TABLES, UsageError, add_flags, load, new_parser

LIVE_SOURCES = ("rtsp://", "rtsps://", "rtmp://", "http://", "https://", "udp://", "tcp://", "srt://", "ros2:")
"""Sources a camera connects to (and retries): never opened by ``up`` itself."""


class Problems(list):
    """One line per problem; ``check(fn, ...)`` runs ``fn`` and keeps its UsageError."""

    def check(self, fn, *args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except UsageError as exc:
            self.extend(str(exc).splitlines())
        return None

    def raise_all(self) -> None:
        if self:
            raise UsageError("\n".join(dict.fromkeys(self)))  # each line once


def is_live(spec: str) -> bool:
    return spec.startswith(LIVE_SOURCES) or spec.isdigit() or spec.startswith("/dev/video")


def check_source(spec: str) -> None:
    """A file, folder, recording or pattern opens (and is closed again); a live source is left
    to its camera, which retries it while offline."""
    if is_live(spec):
        return
    from services.sources.source import open_source

    open_source(spec).close()


def check_model(path: str, classes: list[str]) -> object:
    from services.detector.model import ModelError, load_model

    try:
        detector = load_model(path)
        if classes:
            detector.class_ids_for(classes)
        return detector
    except (ModelError, ValueError) as exc:
        raise UsageError(str(exc).strip("'\"")) from None


def child_settings(service: str, flags: list[str], env: dict[str, str] | None = None):
    """The settings ``service`` would run with, given ``flags``: its own parser and checks."""
    module_name, class_name = TABLES[service]
    module = importlib.import_module(module_name)
    cls = getattr(module, class_name)
    parser = new_parser(f"visionmesh {service}", service)
    add = getattr(module, "add_arguments", None)
    add(parser) if add else add_flags(parser, cls)
    env = {**os.environ, **(env or {})}
    settings = load(cls, service, parser.parse_args(flags), env=env, check_file=False)
    validate = getattr(module, "validate", None)
    if service == "camera" and validate is not None:
        validate(settings)
    return settings


def resolve_asset(name: str, folder: str) -> str | None:
    return str(assets.resolve(name, folder or None))


def check_all(
    s, known_services, children: list[tuple[str, list[str], dict[str, str]]], sources: list[str], problems: Problems
) -> None:
    """Every check of ``up``: ``children`` holds each child's (service, flags, env)."""
    problems.check(check_up, s, known_services)
    for spec in sources:
        problems.check(check_source, spec)
    classes: list[str] = []
    for service, flags, env in children:
        settings = problems.check(child_settings, service, flags, env)
        if settings is not None and service == "detector":
            classes = list(settings.classes)
    if any(child[0] == "detector" for child in children):
        model = s.model or problems.check(resolve_asset, "yolox_nano", s.assets)
        if model:
            problems.check(check_model, model, classes)
    problems.raise_all()
