"""The monitor's events log points into a running recording: each event logged while
``visionmesh record`` runs has ``recording: {file, offset_s}``, its file the recorder's and its
offset measured from the file's first log time (read back with the mcap reader)."""

from __future__ import annotations

import json
import signal
import time

import zenoh
from mcap.reader import make_reader

from services.monitor.events_log import EventsLog, RecordingPointer
from shared import messages as m
from shared import rosmsg
from tests import samples


def event(event_id: int, stamp_ns: int) -> m.TrackEvent:
    box = (1.0, 2.0, 3.0, 4.0)
    return samples.event(
        "new", 1, seq=event_id, stamp_ns=stamp_ns, event_id=event_id, tracker="tracker#t1", best_box=box
    )


def status(state: str, info: dict) -> m.Status:
    return samples.status("tool", "rec", state, info=info)


def test_pointer_uses_the_event_stamp_within_the_recording_else_its_arrival(tmp_path):
    pointer = RecordingPointer()
    assert pointer.pointer(5_000_000_000) is None  # no recorder: no pointer
    pointer.on_status(status("ready", {"output": "/r/a.mcap", "output_start_ns": "2000000000"}))
    assert pointer.pointer(5_500_000_000, now_ns=6_000_000_000) == {"file": "/r/a.mcap", "offset_s": 3.5}
    # a replayed event stamped long before the recording began: where it arrived
    assert pointer.pointer(1_000, now_ns=6_000_000_000) == {"file": "/r/a.mcap", "offset_s": 4.0}
    log = EventsLog(tmp_path / "events.jsonl")
    log.write(event(0, 5_500_000_000), pointer.pointer(5_500_000_000, now_ns=6_000_000_000))
    pointer.on_status(status("stopping", {"output": "/r/a.mcap", "output_start_ns": "2000000000"}))
    log.write(event(1, 5_600_000_000), pointer.pointer(5_600_000_000))
    log.close()
    lines = [json.loads(line) for line in (tmp_path / "events.jsonl").read_text().splitlines()]
    assert lines[0]["recording"] == {"file": "/r/a.mcap", "offset_s": 3.5} and "recording" not in lines[1]


def logged(path) -> list[dict]:
    try:
        return [json.loads(line) for line in path.read_text().splitlines()]
    except (OSError, ValueError):
        return []


def test_the_monitor_logs_where_each_event_is_in_the_recording(mesh, tmp_path):
    log_path, out = tmp_path / "events.jsonl", tmp_path / "rec.mcap"
    mesh.start("monitor", "monitor", "--http", "", "--events-log", str(log_path))
    mesh.wait_ready("monitor", "*")
    pub = mesh.session.declare_publisher("vm/cam0/events", encoding=zenoh.Encoding(m.TrackEvent.wire_encoding()))
    sent: dict[int, int] = {}

    def send_until(condition, first_id: int, timeout: float = 20.0) -> dict:
        deadline, event_id = time.monotonic() + timeout, first_id
        while time.monotonic() < deadline:
            sent[event_id] = time.time_ns()
            pub.put(m.encode(event(event_id, sent[event_id])))
            event_id += 1
            time.sleep(0.2)
            done = [line for line in logged(log_path) if condition(line)]
            if done:
                return done[-1]
        raise AssertionError(f"not logged: {logged(log_path)[-3:]}")

    before = send_until(lambda line: True, 0)
    assert "recording" not in before  # no recorder yet
    rec = mesh.start("record", "record", str(out), "--images", "none")
    mesh.wait_ready("tool", "*", proc=rec)

    def at_its_start(line) -> bool:  # the recorder's start is its first message's log time by now
        start = int(mesh.stats("tool", "*").info.get("output_start_ns", "0"))
        offset = round((sent[line["event_id"]] - start) / 1e9, 3)
        return line.get("recording", {}).get("offset_s") == offset

    pointed = send_until(at_its_start, 1000)
    rec.popen.send_signal(signal.SIGINT)
    assert rec.wait(15) == 0, rec.log()[-3000:]
    with open(out, "rb") as f:
        first_log_time = make_reader(f).get_summary().statistics.message_start_time
        f.seek(0)
        recorded_ids = {  # the default recording's events: std_msgs/String, the event as JSON
            json.loads(rosmsg.deserialize(msg.data, rosmsg.STRING).data)["event_id"]
            for _, _, msg in make_reader(f).iter_messages(topics=["/cam0/events"])
        }
    assert pointed["recording"] == {
        "file": str(out.resolve()),
        "offset_s": round((sent[pointed["event_id"]] - first_log_time) / 1e9, 3),
    }
    assert pointed["event_id"] in recorded_ids  # the event it points to is in that file
