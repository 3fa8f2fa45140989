"""#29: a mistyped command gets "did you mean"; echo's --field walks names and list indices."""

from __future__ import annotations

import subprocess

import pytest

from services.tools.topics import field_of
from shared.procs import visionmesh
from shared.settings import UsageError


@pytest.mark.parametrize(("typed", "meant"), [("lsit", "list"), ("ecoh", "echo"), ("trakcer", "tracker")])
def test_a_mistyped_command_gets_did_you_mean(typed, meant):
    done = subprocess.run(visionmesh(typed), capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    said = f"unknown command {typed!r}: did you mean {meant!r}? (visionmesh --help lists them all)"
    assert done.stderr.splitlines() == [f"visionmesh {typed}: error: {said}"]


def test_a_command_like_none_lists_them_all():
    done = subprocess.run(visionmesh("xyzzy"), capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "(choose from up, camera," in done.stderr


def test_field_of_walks_names_and_indices():
    record = {"key": "vm/cam0/tracks", "type": "Tracks", "tracks": [{"id": 3, "box": [1, 2, 3, 4]}], "seq": 7}
    assert field_of(record, "seq") == 7
    assert field_of(record, "tracks.0.box.2") == 3
    assert field_of(record, "tracks.-1.id") == 3
    for bad in ("nope", "tracks.1", "tracks.0.box.x", "seq.0"):
        with pytest.raises(UsageError, match=f"--field {bad}: Tracks on vm/cam0/tracks has no"):
            field_of(record, bad)
