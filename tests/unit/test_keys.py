import pytest

from shared.keys import Keys, check_camera_id


def test_keys_layout():
    k = Keys("vm")
    assert k.frame("cam0") == "vm/cam0/frame"
    assert k.detections() == "vm/*/detections"
    assert k.tracks("a") == "vm/a/tracks" and k.events("a") == "vm/a/events"
    assert k.event_history("a") == "vm/a/events/history"
    assert k.liveliness("detector", "d1") == "vm/svc/detector/d1"
    assert k.status("camera", "c") == "vm/svc/camera/c/status"
    assert k.stats("tracker", "t") == "vm/svc/tracker/t/stats"
    assert k.monitor_stats() == "vm/monitor/stats"


def test_prefix_keeps_deployments_apart():
    assert Keys("site/a").frame("c") == "site/a/c/frame"
    assert Keys("site/a").parse("site/a/c/frame") == ("c", "frame")
    with pytest.raises(ValueError):
        Keys("site/a").parse("vm/c/frame")


def test_parse_service():
    assert Keys().parse_service("vm/svc/detector/d-1/status") == ("detector", "d-1")


@pytest.mark.parametrize("bad", ["", "a/b", "a*", "$x", "svc", "monitor", "x" * 65])
def test_bad_camera_ids(bad):
    with pytest.raises(ValueError):
        check_camera_id(bad)


def test_bad_prefix():
    with pytest.raises(ValueError):
        Keys("vm/**")
