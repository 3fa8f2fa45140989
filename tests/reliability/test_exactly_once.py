"""Lossless means exactly once, whatever service is killed -9, at any moment, alone or two together.

Each run is the whole demo video through `visionmesh up --flow lossless --no-loop`, with one
child killed -9 early, midway or near the end (twice for detector replicas, each in turn), or two
children killed together (camera + tracker, detector + tracker, camera + detector), and must end
as if nothing happened: every frame detected, tracked and counted once, six persons, one new and
one end per object, event ids without gaps, and `up` exiting 0.
"""

import pytest

from tests.reliability.lossless_run import VIDEO, check_exactly_once, frame_count, lossless_run

POINTS = {"early": 60, "middle": 700, "late": 1330}


@pytest.fixture(scope="module")
def frames(shared_data):
    return frame_count(shared_data / VIDEO)


@pytest.mark.timeout(400)
@pytest.mark.parametrize("point", list(POINTS))
@pytest.mark.parametrize("instance", ["tracker", "cam0", "detector-0", "monitor"])
def test_kill_one_service(shared_data, tmp_path, frames, instance, point):
    run = lossless_run(shared_data, tmp_path, kills=[(instance, POINTS[point])])
    check_exactly_once(run, frames)


@pytest.mark.timeout(400)
def test_kill_each_replica_in_turn(shared_data, tmp_path, frames):
    run = lossless_run(
        shared_data, tmp_path, kills=[("detector-0", 400), ("detector-1", 900)], extra=("--replicas", "2")
    )
    check_exactly_once(run, frames)


@pytest.mark.timeout(400)
@pytest.mark.parametrize("point", list(POINTS))
@pytest.mark.parametrize("pair", ["cam0+tracker", "detector-0+tracker", "cam0+detector-0"])
def test_kill_two_services_at_once(shared_data, tmp_path, frames, pair, point):
    """#26: camera and tracker killed together lost 20 frames: the new camera's frames were
    detected before the new tracker listened, and nothing told the camera so."""
    run = lossless_run(shared_data, tmp_path, kills=[(pair, POINTS[point])])
    check_exactly_once(run, frames)
