"""#25: the launcher's files (up, the CLI, the tools, the registry and the shared modules they
stand on) have every function at cyclomatic complexity <= 15 and type-check with mypy."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
FILES = [
    "services/up/launcher.py",
    "services/up/run.py",
    "services/up/supervisor.py",
    "services/up/preflight.py",
    "services/up/cameras.py",
    "services/up/checks.py",
    "services/up/status_line.py",
    "services/cli.py",
    "services/__main__.py",
    "services/router.py",
    "services/tools",
    "shared/settings.py",
    "shared/zsession.py",
    "shared/keys.py",
    "shared/procs.py",
    "shared/faults.py",
    "shared/rates.py",
    "shared/registry.py",
    "shared/checks.py",
]


def _tool(name: str) -> str:
    exe = Path(sys.executable).with_name(name)
    if not exe.exists():
        pytest.skip(f"{name} is not installed: pip install -e '.[dev]' installs it")
    return str(exe)


def test_every_function_at_complexity_15_or_less():
    args = ["check", "--select", "C901", "--config", "lint.mccabe.max-complexity=15", *FILES]
    done = subprocess.run([_tool("ruff"), *args], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stdout[-4000:]


@pytest.mark.timeout(600)
def test_mypy_is_clean():
    args = ["--ignore-missing-imports", "--follow-imports=silent", *FILES]
    done = subprocess.run([_tool("mypy"), *args], cwd=REPO, capture_output=True, text=True, timeout=550)
    assert done.returncode == 0, done.stdout[-4000:]
