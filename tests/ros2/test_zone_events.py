"""``visionmesh ros2``: zone events on a topic of their own (#30). ``/<cam>/zone_events``
(std_msgs/String, the event as JSON) is advertised once the camera's first zone event arrives;
the ROS side is written here from the documented format (../shared/ros2-notes.md) and decoded
with rosbags, whose own type hash names the key."""

from __future__ import annotations

import json
import time

from rosbags.typesys import Stores, get_typestore

from shared import messages as m

TS = get_typestore(Stores.ROS2_JAZZY)
STRING_DDS = "std_msgs::msg::dds_::String_"


def _tokens(mesh) -> list[str]:
    return [str(r.ok.key_expr) for r in mesh.session.liveliness().get("@ros2_lv/0/**", timeout=1) if r.ok]


def _zone_event(seq: int) -> m.ZoneEvent:
    return m.ZoneEvent(camera_id="cam0", tracker="tracker-0#a1", kind="cross", zone="door", direction="in",
                       track_id=4, object_id=2, label="person", seq=seq, stamp_ns=1_700_000_000_000_000_000 + seq,
                       speed_mps=1.25)  # fmt: skip


def test_zone_events_as_json_strings_advertised_on_the_first(mesh):
    key = f"0/cam0/zone_events/{STRING_DDS}/{TS.hash_rihs01('std_msgs/msg/String')}"
    got: list[str] = []
    sub = mesh.session.declare_subscriber(
        key, lambda s: got.append(TS.deserialize_cdr(s.payload.to_bytes(), "std_msgs/msg/String").data)
    )
    bridge = mesh.start("ros2", "ros2", "--cameras", "cam0", "--instance", "ros2")
    mesh.wait_ready("bridge", "ros2", proc=bridge)
    assert not [t for t in _tokens(mesh) if "zone_events" in t], "advertised before any zone event"
    seq = 0
    deadline = time.monotonic() + 20
    while len(got) < 3 and time.monotonic() < deadline:
        seq += 1
        mesh.session.put("vm/cam0/zones", m.encode(_zone_event(seq)), encoding=m.ZoneEvent.wire_encoding())
        time.sleep(0.1)
    sub.undeclare()
    assert len(got) >= 3, bridge.log()
    first = json.loads(got[0])
    sent = m.to_builtins(_zone_event(first["seq"]))
    assert first == sent
    assert first["kind"] == "cross" and first["direction"] == "in" and first["zone"] == "door"
    (token,) = [t for t in _tokens(mesh) if "/MP/" in t and "%cam0%zone_events/" in t]
    assert token.split("/")[10] == STRING_DDS
    assert mesh.stats("bridge", "ros2").counters.get("zone_events_sent", 0) >= 3
