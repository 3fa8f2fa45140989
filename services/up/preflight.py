"""Everything ``visionmesh up`` checks before any child starts, all reported at once.

Each check appends one line per problem: the settings file, every asset (a checksum mismatch
named with both hashes), every source, the model, and each child's own flags parsed by that
service's own parser and settings. Streams and webcams are not opened here: a single-client
stream would be taken by the probe, and one offline at start is retried by its camera.

The checks run in a child process (``python -m services.up.preflight``, see :func:`run_checks`):
they import every service and load the model, and ``up``, a supervisor that runs for hours,
keeps none of that (onnxruntime, OpenCV, numba) in its own memory. The child answers with the
problems and, for each child of ``up``, its settings as one encoded object
(``shared.settings.hand_over``), which that child decodes instead of parsing flags again.
"""

from __future__ import annotations

import importlib
import os
import subprocess
import sys
import time
from collections.abc import Callable

import msgspec

from services.up.checks import check_up
from shared import assets, registry
from shared.procs import spawn
from shared.settings import UsageError, add_flags, hand_over, load, new_parser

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
    module = importlib.import_module(registry.BY_NAME[service].module)
    cls = registry.settings_class(service)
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


class ChildSpec(msgspec.Struct):
    """A child of ``up`` as pre-flight sees it: its service, the flags ``up`` gives it (its own
    ``--<service>-args`` included) and the environment it adds."""

    service: str
    flags: list[str]
    env: dict[str, str] = {}


class Request(msgspec.Struct):
    up: msgspec.Raw
    """The UpSettings, encoded."""
    known: list[str]
    children: list[ChildSpec]
    sources: list[str]


class Answer(msgspec.Struct):
    problems: list[str]
    settings: list[str]
    """Per child, the value of HANDED_ENV for it ("" where its settings had a problem)."""


def check_all(s, known_services, children: list[ChildSpec], sources: list[str], problems: Problems) -> list[str]:
    """Every check of ``up``; returns each child's settings, encoded (problems.raise_all is the
    caller's)."""
    problems.check(check_up, s, known_services)
    for spec in sources:
        problems.check(check_source, spec)
    classes: list[str] = []
    handed = []
    for child in children:
        settings = problems.check(child_settings, child.service, child.flags, child.env)
        handed.append(hand_over(child.service, settings) if settings is not None else "")
        if settings is not None and child.service == "detector":
            classes = list(settings.classes)
    if any(child.service == "detector" for child in children):
        model = s.model or problems.check(resolve_asset, "yolox_nano", s.assets)
        if model:
            problems.check(check_model, model, classes)
    return handed


PREFLIGHT_TIMEOUT_S = 300.0
"""A model load on a loaded machine can take a while; a hung check must still end."""


class Interrupted(Exception):
    """A signal came while the checks ran: they were stopped, nothing was started."""


def run_checks(
    s,
    known_services,
    children: list[ChildSpec],
    sources: list[str],
    problems: Problems,
    stopped: Callable[[], bool] | None = None,
) -> list[str]:
    """:func:`check_all` in a child process; its problems are added to ``problems``. The child
    is killed, and Interrupted raised, as soon as ``stopped()`` (a signal to ``up``)."""
    request = Request(msgspec.Raw(msgspec.json.encode(s)), list(known_services), children, sources)
    proc = spawn(
        [sys.executable, "-m", "services.up.preflight"],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        out, err = _communicate(proc, msgspec.json.encode(request), stopped or (lambda: False))
    except subprocess.TimeoutExpired:
        problems.append(f"the pre-flight checks took longer than {PREFLIGHT_TIMEOUT_S:.0f} s")
        return [""] * len(children)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    try:
        answer = msgspec.json.decode(out, type=Answer)
    except msgspec.DecodeError:
        tail = err.decode(errors="replace").strip().splitlines()[-1:] or [f"exit {proc.returncode}"]
        problems.append(f"the pre-flight checks failed: {tail[0]}")
        return [""] * len(children)
    problems.extend(answer.problems)
    return answer.settings


def _communicate(proc: subprocess.Popen, request: bytes, stopped: Callable[[], bool]) -> tuple[bytes, bytes]:
    deadline = time.monotonic() + PREFLIGHT_TIMEOUT_S
    given: bytes | None = request
    while True:
        if stopped():
            raise Interrupted
        try:
            return proc.communicate(given, timeout=0.1)
        except subprocess.TimeoutExpired:
            given = None  # sent once; communicate() carries on with the rest
            if time.monotonic() > deadline:
                raise


def main() -> int:
    """The pre-flight child: a Request on stdin, an Answer on stdout."""
    from services.up.settings import UpSettings
    from shared.zsession import init_logging

    init_logging()
    answer_to = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)  # whatever a service prints on import goes to stderr, not into the answer
    request = msgspec.json.decode(sys.stdin.buffer.read(), type=Request)
    s = msgspec.json.decode(request.up, type=UpSettings)
    problems = Problems()
    handed = check_all(s, request.known, request.children, request.sources, problems)
    with answer_to:
        answer_to.write(msgspec.json.encode(Answer(list(dict.fromkeys(problems)), handed)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
