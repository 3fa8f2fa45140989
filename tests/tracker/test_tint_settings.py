"""One settings file declares zones once (#30): its top-level ``[[zones]]``, ``[[lines]]`` and
``[[ground]]`` reach every settings class that declares them (the tracker's, the monitor's), a
service's own table overrides them, and a bad zone stops the tracker with one line, exit 2."""

from __future__ import annotations

import subprocess
import sys

import pytest

from services.camera.service import CameraSettings
from services.monitor.settings import MonitorSettings
from services.tracker.service import TrackerSettings
from shared.settings import UsageError, load

ZONES = """
[[zones]]
name = "bay"
camera = "cam0"
polygon = [[250, 0], [400, 0], [400, 300], [250, 300]]
inertia_s = 0.5

[[lines]]
name = "door"
camera = "cam0"
start = [200, 0]
end = [200, 432]

[[ground]]
camera = "cam0"
homography = [0.01, 0, 0, 0, 0.01, 0, 0, 0, 1]
"""


def _load(cls, section: str, text: str, tmp_path):
    path = tmp_path / "vm.toml"
    path.write_text(text)
    return load(cls, section, None, env={"VISIONMESH_SETTINGS": str(path)})


def test_top_level_zone_tables_reach_the_tracker_and_the_monitor(tmp_path):
    tracker = _load(
        TrackerSettings, "tracker", 'prefix = "site"\n' + ZONES + '[tracker]\nflow = "lossless"\n', tmp_path
    )
    monitor = _load(MonitorSettings, "monitor", ZONES, tmp_path)
    assert [z.name for z in tracker.zones] == [z.name for z in monitor.zones] == ["bay"]
    assert tracker.zones[0].inertia_s == 0.5 and tracker.zones[0].polygon[1] == [400.0, 0.0]
    assert [ln.name for ln in tracker.lines] == [ln.name for ln in monitor.lines] == ["door"]
    assert tracker.ground[0].homography[0] == 0.01 and tracker.flow == "lossless" and tracker.prefix == "site"
    camera = _load(CameraSettings, "camera", ZONES, tmp_path)  # declares none of them: not handed
    assert camera.camera_id == "cam0"


def test_a_services_own_table_overrides_the_top_level_zones(tmp_path):
    own = '[[tracker.zones]]\nname = "dock"\ncamera = "cam1"\npolygon = [[0, 0], [9, 0], [9, 9]]\n'
    assert [z.name for z in _load(TrackerSettings, "tracker", ZONES + own, tmp_path).zones] == ["dock"]
    assert [z.name for z in _load(MonitorSettings, "monitor", ZONES + own, tmp_path).zones] == ["bay"]


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ('zones = "bay"\n', "zones must be an array of tables ([[zones]])"),
        ('[zones]\nname = "bay"\n', "zones must be an array of tables ([[zones]])"),
        ('[[zones]]\nname = "bay"\ncamera = "c"\npolygon = "square"\n', "zones"),
    ],
)
def test_a_malformed_zone_table_is_one_line(tmp_path, text, problem):
    with pytest.raises(UsageError) as err:
        _load(TrackerSettings, "tracker", text, tmp_path)
    assert problem in str(err.value) and "\n" not in str(err.value)


def test_the_tracker_refuses_a_bad_zone_with_one_line_and_exit_2(tmp_path):
    path = tmp_path / "vm.toml"
    path.write_text(ZONES + '[[zones]]\nname = "door"\ncamera = "cam0"\npolygon = [[0, 0], [9, 0], [9, 9]]\n')
    done = subprocess.run(
        [sys.executable, "-m", "services", "tracker", "--settings", str(path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "'door' is used twice" in lines[0], done.stderr
