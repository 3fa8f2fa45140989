"""The type checker, as pyproject.toml configures it, finds nothing in shared/ and services/
(the strict modules listed there included): the interfaces between the parts are checked."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def test_mypy_is_clean():
    exe = Path(sys.executable).with_name("mypy")
    if not exe.exists():
        pytest.skip("mypy is not installed: pip install -e '.[dev]' installs it")
    done = subprocess.run([str(exe)], cwd=REPO, capture_output=True, text=True, timeout=600, check=False)
    assert done.returncode == 0, done.stdout[-6000:] + done.stderr[-2000:]
