"""The README's commands, run as written: in a fresh clone with the test material beside it
(``../shared/data``), offline, through the venv the README sets up (this one: installing again
would need the network and minutes)."""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
README = (REPO / "README.md").read_text()


def blocks() -> list[str]:
    return re.findall(r"```sh\n(.*?)```", README, flags=re.S)


def test_the_two_commands_are_the_setup_the_ci_runs():
    setup_run, setup_test = (b.strip() for b in blocks()[:2])
    assert setup_run.startswith("python3 -m venv .venv && .venv/bin/pip install -e") and "visionmesh up" in setup_run
    assert "--assets ../shared/data" in setup_run  # offline as written, beside the test material
    ci = (REPO / ".ci" / "run").read_text()
    install, _, test = setup_test.rpartition(" && ")
    assert install in ci and test.split(" ", 1)[1] in ci.replace("$(cd .. && pwd)/shared/data", "../shared/data")


@pytest.fixture
def fresh_clone(tmp_path, shared_data):
    """``git clone`` of this checkout with ``../shared`` beside it, as CI lays it out."""
    subprocess.run(["git", "clone", "-q", str(REPO), str(tmp_path / "main")], check=True, timeout=120)
    (tmp_path / "shared").symlink_to(Path(shared_data).resolve().parent)
    return tmp_path / "main"


def run_as_written(command: str, cwd: Path, timeout: float) -> subprocess.CompletedProcess:
    """``command`` from the README, its ``visionmesh`` the venv's (the clone's code on the path)."""
    argv = shlex.split(command)
    assert argv[0] == "visionmesh", command
    env = {k: v for k, v in os.environ.items() if k != "VISIONMESH_ASSETS"}  # only what it says
    env["PYTHONPATH"] = str(cwd)
    return subprocess.run(
        [sys.executable, "-m", "services", *argv[1:]],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


def test_the_finite_lossless_run_counts_the_six_people(fresh_clone):
    command = next(line for b in blocks() for line in b.splitlines() if "--flow lossless" in line)
    done = run_as_written(command, fresh_clone, timeout=900)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-3000:]
    summary = json.loads((fresh_clone / "s.json").read_text())
    assert summary["cameras"]["cam0"]["unique"] == {"person": 6}  # the video's own description
    assert "frames in 1394, detected 1394, tracked 1394" in done.stdout
