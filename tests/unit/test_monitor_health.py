"""services/monitor/health.py: /healthz says why a stage is down or stalled."""

from __future__ import annotations

from services.monitor.health import problems
from services.monitor.stats import Services
from tests import samples

S = 1_000_000_000


def status(service, instance, stamp_ns, state="ready", info=None):
    return samples.status(service, instance, state, stamp_ns, info=info or {})


def test_down_stalled_error_and_finished():
    book = Services()
    for service, instance in [
        ("camera", "cam0"),
        ("detector", "detector-0"),
        ("tracker", "tracker"),
        ("camera", "cam1"),
    ]:
        book.on_token(service, instance, True, 0)
    book.on_status(status("camera", "cam0", 99 * S))
    book.on_status(status("tracker", "tracker", 90 * S))  # heartbeat 10 s old
    book.on_status(status("camera", "cam1", 99 * S, "end_of_stream"))
    book.on_token("camera", "cam1", False, 99 * S)  # finished: not down
    assert problems(book.by_key.values(), 100 * S) == ["tracker tracker is stalled (no heartbeat for 10 s)"]
    book.on_token("detector", "detector-0", False, 88 * S)
    book.on_status(status("camera", "cam0", 100 * S, "error", {"last_error": "read failed"}))
    assert problems(book.by_key.values(), 100 * S) == [
        "camera cam0 is in error: read failed",
        "detector is down (detector-0 left 12 s ago)",
        "tracker tracker is stalled (no heartbeat for 10 s)",
    ]


def test_skipped_frames_per_camera_are_a_counter_copied_from_status():
    from prometheus_client.parser import text_string_to_metric_families

    from services.monitor.metrics import Metrics

    metrics = Metrics()
    skipped = {"frames_skipped.cam0": 7, "frames_skipped.cam1": 2}
    st = samples.status("detector", "detector-0", "ready", 1, host="elsewhere", counters=skipped)
    metrics.service_status(st)
    families = {f.name: f for f in text_string_to_metric_families(metrics.exposition().decode())}
    skipped = {s.labels["camera"]: s.value for s in families["visionmesh_frames_skipped"].samples}
    assert families["visionmesh_frames_skipped"].type == "counter" and skipped == {"cam0": 7, "cam1": 2}
    assert "visionmesh_process_cpu_seconds" not in [s.name for f in families.values() for s in f.samples]
