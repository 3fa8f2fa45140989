"""Fixtures shared by the whole suite."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from shared.assets import override_dir

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The real test material (``../shared/data`` or ``$VISIONMESH_ASSETS``)."""
    path = override_dir(beside_checkout=True)
    if not (path / "models").is_dir():
        pytest.fail(f"test assets not found at {path}; set VISIONMESH_ASSETS")
    return path


@pytest.fixture(scope="session")
def yolox_model(shared_data: Path) -> Path:
    return shared_data / "models" / "yolox_nano.onnx"


@pytest.fixture
def mesh(tmp_path):
    """A private router on a free port; every service a test starts connects to it."""
    from tests.harness import Mesh

    mesh = Mesh(tmp_path)
    try:
        yield mesh
    finally:
        mesh.close()


def needs_tool(*names: str, package: str = "") -> str:
    """The path of the first of ``names`` on PATH; else the test is skipped, saying which tool is
    missing and how to get it (.ci/run installs them all, so CI runs every such test; pytest's
    ``-ra`` lists each skip and its reason at the end of the run)."""
    for name in names:
        path = shutil.which(name)
        if path:
            return path
    pytest.skip(f"{names[0]} is not on PATH: apt-get install {package or names[0]} (.ci/run does)")
