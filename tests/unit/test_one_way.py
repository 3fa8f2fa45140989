"""Issue 21: each of these has one home; the variants it replaced must not come back.

examples/ builds its own Zenoh config on purpose: each example stands alone, as in
zenoh-python's examples, for users who copy one out of the repository.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
CODE = [p for d in ("services", "shared", "bench", "tests") for p in (REPO / d).rglob("*.py")]

VARIANTS = {  # pattern -> the one file allowed to hold it
    r"zenoh\.Config\(\)": "shared/zsession.py",  # one way to build a config: closed_config
    r"^def wait_for\(": "shared/procs.py",  # one wait on a condition
    r"^def (?:free_port|port_is_free)\(": "shared/procs.py",
    r"SystemExit\(2\)|sys\.exit\(2\)": None,  # usage errors are UsageError
    r"\b_procs\b|_port_free\b|def _fail\(": None,  # the old toolkits and error helpers
    r"^IMAGE_(?:SUFFIXES|EXTS) =": "services/sources/source.py",
    r"^def resolve_source\(": "shared/assets.py",
    r"^def layout\(": "services/detector/layout.py",
}


@pytest.mark.parametrize("pattern", list(VARIANTS))
def test_one_home(pattern):
    here = Path(__file__).relative_to(REPO).as_posix()
    found = sorted(
        p.relative_to(REPO).as_posix()
        for p in CODE
        if p.relative_to(REPO).as_posix() != here and re.search(pattern, p.read_text(), re.MULTILINE)
    )
    home = VARIANTS[pattern]
    assert found == ([home] if home else []), found
