"""``visionmesh calibrate`` as a user runs it: pairs in, the plane's error and a [[ground]] table out."""

from __future__ import annotations

import subprocess
import tomllib

from services.zones.shapes import apply_homography
from shared.procs import visionmesh
from tests.zones.test_homography import CORNERS, pairs


def calibrate(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(visionmesh("calibrate", *args), capture_output=True, text=True, timeout=60, check=False)


def test_the_printed_table_maps_the_pixels_to_their_ground_positions(tmp_path):
    flags = [f"--pair={u},{v}={x},{y}" for u, v, x, y in pairs(CORNERS[:4])]
    file = tmp_path / "pairs.txt"
    file.write_text("# u v x y\n" + "\n".join(" ".join(str(c) for c in p) for p in pairs(CORNERS[4:])) + "\n")
    done = calibrate("--camera", "door", "--frame", "map", *flags, "--pairs", str(file))
    assert done.returncode == 0, done.stderr
    assert "from 6 point pairs: reprojection error rms 0.0 cm" in done.stderr
    table = tomllib.loads(done.stdout)["ground"][0]
    assert (table["camera"], table["frame"]) == ("door", "map")
    for u, v, x, y in pairs(CORNERS):
        gx, gy = apply_homography(table["homography"], (u, v))
        assert abs(gx - x) < 1e-4 and abs(gy - y) < 1e-4


def test_bad_pairs_are_one_line_and_exit_2(tmp_path):
    for args, problem in (
        (["--pair", "1,2=3"], "expected U,V=X,Y"),
        (["--pair", "0,0=0,0"], "4 or more point pairs"),
        (["--pairs", str(tmp_path / "missing.txt")], "cannot read"),
    ):
        done = calibrate(*args)
        assert done.returncode == 2 and problem in done.stderr and "Traceback" not in done.stderr, done.stderr
