"""Honest summaries with the motion gate (#27): frames detected, skipped by the gate and dropped
by the live flow are three separate counts; drops are never hidden as 'lost 0' by a subtraction.
The summary is built from a stats document as the monitor serves it (services/monitor/run_summary.py)."""

from __future__ import annotations

from services.monitor.run_summary import build_summary, summary_lines


def _camera(frames_in: int, seen: int, gate_skipped_seen: int, tracked: int, last_seq: int | None = None) -> dict:
    return {
        "frames_in": frames_in,
        "frames_detected": max(seen, tracked),  # as the authority merge reports it today
        "frames_tracked": tracked,
        "frames_skipped": gate_skipped_seen,
        "stages": {"detections": {"frames": seen}},
        "end_of_stream_seq": last_seq,
        "unique": {"person": 2},
        "latency_ms": {},
        "inference_ms": {},
        "events": {"new": 2, "end": 2},
    }


def _detector(**counters: int) -> dict:
    return {"service": "detector", "instance": "d", "counters": {k.replace("__", "."): v for k, v in counters.items()}}


OBJECTS = {"new": 2, "end": 2, "without_end": 0}


def test_a_live_run_that_dropped_frames_says_so():
    """400 frames: the gate skipped 60, the live flow dropped 85, 255 were inferred and tracked."""
    snap = {
        "cameras": {"cam0": _camera(400, 255, 60, 315)},
        "services": [_detector(frames_detected__cam0=255, frames_gate_skipped__cam0=60, frames_dropped__cam0=85)],
    }
    cam = build_summary(snap, OBJECTS, [])["cameras"]["cam0"]
    assert (cam["frames_detected"], cam["frames_gate_skipped"], cam["frames_dropped"]) == (255, 60, 85)
    assert cam["lost"] == {"frame": 0, "detections": 0, "tracks": 0}
    line = summary_lines(build_summary(snap, OBJECTS, []))[0]
    assert "frames in 400, detected 255, tracked 315, gate-skipped 60, dropped 85, lost" in line


def test_frames_no_count_explains_are_lost_not_hidden():
    """The gate's skips are tracked but not detected: they are not subtracted twice, and frames
    that were neither detected, skipped nor dropped stay lost."""
    snap = {
        "cameras": {"cam0": _camera(100, 70, 20, 88, last_seq=99)},
        "services": [_detector(frames_detected=70, frames_gate_skipped=20, frames_dropped=0)],  # totals
    }
    cam = build_summary(snap, OBJECTS, [])["cameras"]["cam0"]
    assert (cam["frames_detected"], cam["frames_gate_skipped"], cam["frames_dropped"]) == (70, 20, 0)
    assert cam["lost"] == {"frame": 0, "detections": 10, "tracks": 2}


def test_unsplit_totals_of_several_cameras_are_not_given_to_one():
    snap = {
        "cameras": {"camA": _camera(50, 50, 0, 50), "camB": _camera(50, 40, 0, 40)},
        "services": [_detector(frames_dropped=10), _detector(frames_dropped__camB=4)],
    }
    summary = build_summary(snap, OBJECTS, ["checkpoint was corrupt: counts restarted at frame 7"])
    assert summary["cameras"]["camA"]["frames_dropped"] == 0
    assert summary["cameras"]["camB"]["frames_dropped"] == 4
    assert summary["cameras"]["camB"]["lost"]["detections"] == 6
    assert summary["unique"] == {"person": 4}
    assert summary_lines(summary)[-1] == "summary: checkpoint was corrupt: counts restarted at frame 7"
