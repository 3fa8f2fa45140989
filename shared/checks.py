"""Validators of settings that any service may take: a rate, a file to write, a string of extra
flags. Each raises UsageError with one line naming the setting."""

from __future__ import annotations

import math
import shlex
from pathlib import Path

from shared.settings import UsageError

MAX_FPS = 1000.0
MIN_FPS = 0.001
"""One frame in about 17 minutes: below that a rate is a typo (1e-300 overflowed a sleep)."""


def split_args(name: str, text: str) -> list[str]:
    """``text`` split as a shell would, or UsageError (unbalanced quotes, a trailing escape)."""
    try:
        return shlex.split(text)
    except ValueError as exc:
        raise UsageError(f"invalid setting {name}: {str(exc).lower()} in {text!r}") from None


def check_fps(fps: float | None, name: str = "fps") -> None:
    """None: the source's own rate; 0: as fast as possible; else MIN_FPS to MAX_FPS."""
    if fps is None or fps == 0:
        return
    if fps < 0:
        raise UsageError(f"invalid setting {name}: {fps:g} must be > 0")
    if not math.isfinite(fps) or not MIN_FPS <= fps <= MAX_FPS:
        raise UsageError(f"invalid setting {name}: {fps:g} must be 0 or between {MIN_FPS:g} and {MAX_FPS:g}")


def check_writable_file(path: str, name: str) -> None:
    """``path`` can be written (its folder is made if missing): not a folder, not below a file,
    not on a read-only place. A file this creates to find out is removed again."""
    if not path:
        return
    target = Path(path).expanduser()
    if target.is_dir():
        raise UsageError(f"invalid setting {name}: {path} is a folder, not a file")
    above = next(a for a in target.absolute().parents if a.exists())
    if not above.is_dir():
        raise UsageError(f"invalid setting {name}: cannot write {path} ({above} is not a folder)")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        existed = target.exists()
        with open(target, "a"):
            pass
        if not existed:
            target.unlink()
    except OSError as exc:
        raise UsageError(f"invalid setting {name}: cannot write {path} ({exc.strerror or exc})") from None
