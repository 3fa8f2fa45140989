"""Checks of ``visionmesh up``'s settings that must fail before any child starts: one line,
exit 2, instead of a traceback, a child that fails the same way on every restart, or a run
that loses its summary at the end.

``check_up(settings)`` runs them all; the generic validators it uses (a rate, a file to write,
extra flags) are shared/checks.py's, which the services that take such settings use too.
"""

from __future__ import annotations

import msgspec

from shared.checks import check_fps, check_writable_file, split_args
from shared.settings import UsageError


def check_services(services: list[str], known) -> None:
    if not services:
        raise UsageError(f"invalid setting services: empty; name at least one of {', '.join(known)}")


def check_up(s, known_services=("camera", "detector", "tracker", "monitor")) -> None:
    """Every check of ``UpSettings`` ``s``; UsageError for the first problem."""
    check_services(s.services, known_services)
    for field in msgspec.structs.fields(s):  # camera_args, detector_args...: flags for a child
        if field.name.endswith("_args"):
            split_args(field.name, getattr(s, field.name))
    check_fps(s.fps)
    check_writable_file(s.summary_json, "summary_json")
    check_writable_file(s.events_log, "events_log")
