"""Three separate counts (#27): frames detected, skipped by the motion gate and dropped by the
live flow, each in the monitor's stats, /metrics and the dashboard table; ``lost`` is only what
none of them explains."""

from __future__ import annotations

import json

from prometheus_client.parser import text_string_to_metric_families

from services.monitor.detector_counts import detector_counts
from services.monitor.table import stats_table
from shared import messages as m
from shared.procs import wait_for
from tests import samples
from tests.harness import free_port
from tests.integration.test_monitor_http import get
from tests.monitor.parts import Parts


def _run(parts: Parts, counters: dict[str, int]) -> dict:
    """10 frames: 0-3 inferred, 4-6 skipped by the gate (published, tracked), 7-9 never published
    (the live flow dropped them); the detector's Status says ``counters``."""
    for seq in range(10):
        parts.feed("frame", (parts.keys.header("cam0"), m.FrameHeader(seq=seq, stamp_ns=seq, stream="r")), seq)
    for seq in range(7):
        parts.feed("detections", samples.detections([], seq=seq, stream="r", skipped=seq >= 4), seq)
        parts.feed("tracks", samples.tracks([], seq=seq, stream="r"), seq)
    parts.feed("status", samples.status("detector", "d0", counters=counters))
    return parts.report.snapshot()


def test_each_frame_is_counted_in_one_place():
    snap = _run(Parts(), {"frames_detected": 4, "frames_gate_skipped.cam0": 3, "frames_dropped.cam0": 3})
    cam = snap["cameras"]["cam0"]
    counts = (cam["frames_in"], cam["frames_detected"], cam["frames_gate_skipped"], cam["frames_dropped"])
    assert counts == (10, 4, 3, 3) and cam["frames_tracked"] == 7
    assert cam["lost"]["detections"] == 0 and cam["lost"]["tracks"] == 0
    assert snap["detectors"] == {"frames_detected": 4, "frames_gate_skipped": 3, "frames_dropped": 3}
    assert "detected 4, gate-skipped 3, dropped 3" in stats_table(snap)


def test_drops_nobody_explains_are_lost_not_hidden():
    """Gate-skipped frames are not counted as detected (the tracker tracked them too), so a
    detector that says nothing of its drops leaves them lost."""
    cam = _run(Parts(), {"frames_detected": 4})["cameras"]["cam0"]
    assert (cam["frames_detected"], cam["frames_gate_skipped"], cam["frames_dropped"]) == (4, 3, 0)
    assert cam["lost"]["detections"] == 3


def test_an_older_detectors_names_are_read_as_the_split_ones():
    counts = detector_counts({"frames_detected": 4, "frames_skipped.cam0": 3, "frames_skipped": 5})
    assert counts == {"frames_detected": {"": 4}, "frames_gate_skipped": {"cam0": 3}, "frames_dropped": {"": 5}}


def test_metrics_has_the_three_counts():
    parts = Parts()
    counters = {"frames_detected.cam0": 4, "frames_gate_skipped.cam0": 3, "frames_dropped.cam0": 2}
    parts.metrics.service_status(samples.status("detector", "d0", host="elsewhere", counters=counters))
    families = {f.name: f for f in text_string_to_metric_families(parts.metrics.exposition().decode())}
    for quantity, n in counters.items():
        (sample,) = families[f"visionmesh_detector_{quantity.split('.')[0]}"].samples
        assert sample.value == n and sample.labels["camera"] == "cam0"
    (skipped,) = families["visionmesh_frames_skipped"].samples
    assert skipped.value == 5


def test_a_live_run_reports_what_its_detector_counts(mesh, shared_data):
    """Real processes: a live camera faster than the detector. The monitor's stats and /metrics
    say what the detector's own Status counts, each count apart."""
    port = free_port()
    url = f"http://127.0.0.1:{port}/"
    monitor = mesh.start("monitor", "monitor", "--http", f"127.0.0.1:{port}", "--no-dashboard")
    mesh.start("camera", "camera", "--source", "synthetic:640x480", "--fps", "60")
    detector = mesh.start("detector", "detector", "--instance", "detector-0", "--assets", str(shared_data))
    mesh.wait_ready("detector", "detector-0", timeout=60, proc=detector)
    mesh.wait_ready("monitor", "*", proc=monitor)

    def detected_some():
        cams = json.loads(get(url + "api/stats")[1]).get("cameras", {})
        return cams.get("cam0", {}).get("stages", {}).get("detections", {}).get("frames", 0) >= 20

    wait_for(detected_some, 90, step=0.3, what="20 frames detected", procs=[monitor, detector])
    detector.stop()  # its last Status holds its final counts; nothing changes them after

    def final_counts():
        stats = json.loads(get(url + "api/stats")[1])
        (entry,) = [s for s in stats["services"] if s["instance"] == "detector-0"] or [None]
        if entry is None or entry["state"] != "stopping":
            return None
        return stats, entry

    stats, entry = wait_for(final_counts, 60, step=0.3, what="the detector's last Status", procs=[monitor])
    told = {q: sum(by_camera.values()) for q, by_camera in detector_counts(entry["counters"]).items()}
    assert told.get("frames_detected", 0) > 0, entry["counters"]
    for quantity in ("frames_detected", "frames_gate_skipped", "frames_dropped"):
        assert stats["detectors"][quantity] == told.get(quantity, 0), (quantity, stats["detectors"], told)
    families = {f.name: f for f in text_string_to_metric_families(get(url + "metrics")[1].decode())}
    detected = sum(s.value for s in families["visionmesh_detector_frames_detected"].samples)
    assert detected == told["frames_detected"]
    cam = stats["cameras"]["cam0"]
    assert cam["frames_detected"] >= cam["stages"]["detections"]["frames"]
