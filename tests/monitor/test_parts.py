"""The monitor's parts alone, in process, without Zenoh (services/monitor/: book, authority,
tally, ingest, report, view, web): the same messages a live monitor receives, counted."""

from __future__ import annotations

import threading
import urllib.error
import urllib.request
from contextlib import nullcontext

import numpy as np
import pytest

from services.monitor.limits import Refused
from services.monitor.view import AnnotatedView
from services.monitor.web import WebServer
from shared import messages as m
from tests import samples
from tests.monitor.parts import Parts

MS = 1_000_000


def _frames(parts: Parts, camera: str, seqs, stream: str = "run1") -> None:
    for seq in seqs:
        header = m.FrameHeader(seq=seq, stamp_ns=seq * 100 * MS, stream=stream)
        parts.feed("frame", (parts.keys.header(camera), header), seq * 100 * MS + 5 * MS)


def test_frames_detections_and_tracks_are_counted_per_stage_with_their_gaps():
    parts = Parts()
    _frames(parts, "cam0", [0, 1, 2, 4])  # 3 never came
    for seq in (0, 1, 2):
        parts.feed("detections", samples.detections([], seq=seq, stamp_ns=seq * 100 * MS, stream="run1"), seq * MS)
    parts.feed("detections", samples.detections([], seq=4, stream="run1", skipped=True))  # the motion gate's
    for seq in (0, 2):
        parts.feed("tracks", samples.tracks([samples.track(7, [0, 0, 10, 10])], seq=seq, stream="run1"))
    cam = parts.report.snapshot()["cameras"]["cam0"]
    assert (cam["frames_in"], cam["frames_detected"], cam["frames_tracked"]) == (4, 3, 2)
    assert cam["stages"]["frame"]["seq_gaps"] == 1 and cam["stages"]["tracks"]["seq_gaps"] == 1
    assert cam["frames_skipped"] == 1 and cam["active_tracks"] == 1


def test_an_event_counts_once_and_its_unique_object_too():
    parts = Parts()
    new = samples.event("new", 3, event_id=0)
    assert parts.tally.on_event(new) and not parts.tally.on_event(new)  # a restarted tracker's resend
    parts.feed("event", samples.event("end", 3, event_id=1))
    cam = parts.report.snapshot()["cameras"]["cam0"]
    assert cam["unique"] == {"person": 1} and cam["events"] == {"new": 1, "update": 0, "end": 1}
    assert parts.counters["events_duplicate"] == 1 and len(parts.recent) == 2


def test_the_authorities_counts_win_where_they_know_more():
    """A monitor that started late: the tracker says it tracked 50 frames of run1 and saw the
    camera end at seq 49; the camera says 50 frames went out."""
    parts = Parts()
    tracker = samples.status(
        "tracker",
        "tracker",
        counters={"tracked.cam0": 50, "end_seq.cam0": 49, "unique.cam0.person": 2},
        info={"stream.cam0": "run1"},
    )
    camera = samples.status(
        "camera", "cam0", "end_of_stream", info={"frames": "50", "last_seq": "49", "stream": "run1"}
    )
    parts.feed("status", tracker)
    parts.feed("status", camera)
    cam = parts.report.snapshot()["cameras"]["cam0"]
    assert (cam["frames_in"], cam["frames_tracked"], cam["unique"]) == (50, 50, {"person": 2})
    assert cam["end_of_stream_seq"] == 49 and cam["lost"]["frame"] == 0


def test_liveliness_makes_services_up_and_down_with_restarts():
    parts = Parts()
    parts.token("detector", "d0", True, 1)
    parts.token("detector", "d0", False, 2)
    parts.token("detector", "d0", True, 3)
    parts.feed("token", ("not/a/service/key", True), 4)  # ignored
    (service,) = parts.report.snapshot()["services"]
    assert (service["instance"], service["up"], service["restarts"]) == ("d0", True, 1)


def test_a_camera_past_the_cap_is_refused_and_counted():
    parts = Parts(max_cameras=2)
    _frames(parts, "a", [0])
    _frames(parts, "b", [0])
    with pytest.raises(Refused):
        _frames(parts, "c", [0])
    assert set(parts.report.snapshot()["cameras"]) == {"a", "b"}
    assert parts.book.counters()["cameras_refused"] == 1


def test_the_view_draws_a_watched_camera_from_what_fetch_gives():
    parts = Parts()
    parts.feed("tracks", samples.tracks([samples.track(1, [10, 10, 50, 80])], seq=5, stream="s"))
    asked = []

    def fetch(camera_id, seq, stream):
        asked.append((camera_id, seq, stream))
        return m.FrameHeader(seq=5, stamp_ns=0), np.zeros((120, 160, 3), np.uint8)

    view = AnnotatedView(parts.book, parts.lock, fetch, 5.0, lambda _what: nullcontext(), threading.Event())
    assert view.latest_jpeg("cam0") is None and view.latest_jpeg("unknown") is None
    view.draw_watched(now=0.0)
    assert asked == [("cam0", 5, "s")]
    jpeg = view.latest_jpeg("cam0")
    assert jpeg is not None and jpeg[:2] == b"\xff\xd8"
    assert "unknown" not in parts.book.view_wanted  # an unknown name keeps nothing


def test_the_web_server_serves_a_source_of_its_own():
    parts = Parts()
    _frames(parts, "cam0", [0, 1])

    class Source:
        def snapshot(self):
            return parts.report.snapshot()

        def recent_events(self):
            return list(parts.recent)

        def latest_jpeg(self, _camera_id):
            return None

        def health(self):
            return ["detector is down (d0 left 3 s ago)"]

    counters: dict[str, int] = {}
    server = WebServer(Source(), "127.0.0.1", 0, counters=counters)
    server.start()
    try:
        with urllib.request.urlopen(server.url + "api/stats", timeout=5) as reply:
            assert b'"cam0"' in reply.read()
        with pytest.raises(urllib.error.HTTPError) as unhealthy:
            urllib.request.urlopen(server.url + "healthz", timeout=5)
        assert unhealthy.value.code == 503 and b"detector is down" in unhealthy.value.read()
    finally:
        server.stop()
