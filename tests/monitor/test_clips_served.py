"""The monitor's ``--clips DIR`` (#30): each event links its clip (``/api/events``, the events log),
and ``/clips/<name>`` serves only a plain file in that folder, each refusal counted."""

from __future__ import annotations

import http.client
import json
import os

from services.monitor import clips as monitor_clips
from services.monitor.clips import ClipLinks, check_clip_name
from services.monitor.web import check_request
from services.recorder import clip_index
from services.recorder.clip_index import track_clip, zone_clip
from shared import messages as m
from shared.procs import wait_for
from tests import samples
from tests.harness import free_port


def raw_get(port: int, path: str) -> tuple[int, bytes]:
    """A request with the path exactly as given (urllib would tidy a '..' away)."""
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
    try:
        conn.request("GET", path)
        response = conn.getresponse()
        return response.status, response.read()
    finally:
        conn.close()


def test_clip_names_are_checked_at_the_boundary():
    assert check_clip_name("track_cam0_t-1_3.mcap") and check_clip_name("zone_cam0_t_door_cross-in_3_9.mp4")
    for bad in ("../x.mcap", "a/b.mcap", ".hidden.mcap", "notes.txt", "a..b.mcap", "x.mcap\n", "a\\b.mcap", ""):
        assert not check_clip_name(bad), bad
    allowed = frozenset()
    refused = check_request("GET", "/clips/notes.txt", "127.0.0.1", allowed, True, None, "notes.txt")
    assert refused is not None and refused[:2] == (400, "bad_clip")
    assert check_request("GET", "/clips/a.mcap", "127.0.0.1", allowed, True, None, "a.mcap") is None


def test_the_monitor_names_clips_as_the_recorder_does():
    """The naming rule is written twice (the monitor may not import the recorder): the same names."""
    for args in (("cam0", "t#1", 3), ("cam.a-1", "tracker-0#a1b2", 0), ("c", "t", 12345)):
        for fmt in ("mcap", "mp4"):
            assert monitor_clips.track_clip(*args, fmt) == clip_index.track_clip(*args, fmt)
    for args in (("cam0", "t#1", "door.1", "cross", "in", 3, 9), ("cam0", "t", "bay", "loiter", "", 0, 0)):
        assert monitor_clips.zone_clip(*args) == clip_index.zone_clip(*args)
        assert check_clip_name(monitor_clips.zone_clip(*args))
    assert monitor_clips.CLIP_NAME.pattern == clip_index.CLIP_NAME.pattern


def test_links_follow_from_the_event(tmp_path):
    links = ClipLinks(tmp_path)
    new = samples.event("new", 3, tracker="t#1", event_id=1)
    assert links.link(new) == "/clips/track_cam0_t-1_3.mcap" and links.existing_link(new) == ""
    (tmp_path / "track_cam0_t-1_3.mcap").write_bytes(b"clip")
    assert links.existing_link(new) == "/clips/track_cam0_t-1_3.mcap"
    os.symlink(tmp_path / "track_cam0_t-1_3.mcap", tmp_path / "link.mcap")
    assert links.file("link.mcap") is None and links.file("track_cam0_t-1_3.mcap") is not None


def test_a_running_monitor_links_and_serves_clips_and_nothing_else(mesh, tmp_path):
    clips = tmp_path / "clips"
    clips.mkdir()
    name = track_clip("cam0", "t#1", 3)
    (clips / name).write_bytes(b"MCAP bytes of a clip")
    (tmp_path / "secret.mcap").write_bytes(b"not a clip")
    os.symlink(tmp_path / "secret.mcap", clips / "link.mcap")
    log = tmp_path / "events.jsonl"
    port = free_port()
    monitor = mesh.start("monitor", "monitor", "--http", f"127.0.0.1:{port}", "--no-dashboard", "--clips", str(clips),
                         "--events-log", str(log))  # fmt: skip
    mesh.wait_ready("monitor", "*", proc=monitor)
    assert raw_get(port, "/clips/" + name) == (200, b"MCAP bytes of a clip")
    for path, status in (
        ("/clips/link.mcap", 404),  # a symbolic link out of the folder
        ("/clips/missing.mcap", 404),
        ("/clips/notes.txt", 400),
        ("/clips/..%2Fsecret.mcap", 400),
        ("/clips/%2E%2E%2Fsecret.mcap", 400),
    ):
        got, body = raw_get(port, path)
        assert got == status and b"not a clip" not in body, (path, got, body)
    got, body = raw_get(port, "/clips/../secret.mcap")  # aiohttp resolves the dots: no such route
    assert got == 404 and b"not a clip" not in body

    new = samples.event("new", 3, tracker="t#1", event_id=0)
    zone = m.ZoneEvent(camera_id="cam0", tracker="t#1", kind="enter", zone="bay", track_id=3, label="person",
                       seq=5, stamp_ns=5)  # fmt: skip
    mesh.session.put("vm/cam0/events", m.encode(new), encoding=m.TrackEvent.wire_encoding())
    mesh.session.put("vm/cam0/zones", m.encode(zone), encoding=m.ZoneEvent.wire_encoding())

    def events():
        return json.loads(raw_get(port, "/api/events")[1])

    (record,) = wait_for(events, 20, step=0.3, what="the event", procs=[monitor])
    assert record["clip"] == "/clips/" + name
    wait_for(lambda: log.exists() and len(log.read_text().splitlines()) == 2, 20, what="two log records")
    logged = {r.get("record", "track"): r for r in map(json.loads, log.read_text().splitlines())}  # in any order
    assert logged["track"]["clip"] == "/clips/" + name
    assert logged["zone"]["clip"] == "/clips/" + zone_clip("cam0", "t#1", "bay", "enter", "", 3, 5)
    (token,) = mesh.live_tokens("monitor")
    counters = mesh.stats("monitor", token.rsplit("/", 1)[-1]).counters
    assert counters.get("rejected.http.no_clip") == 2 and counters.get("rejected.http.bad_clip") == 3, counters
