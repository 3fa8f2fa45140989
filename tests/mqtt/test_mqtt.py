"""``visionmesh mqtt`` against a real broker (Debian's mosquitto, started here on a free port) and
a real MQTT subscriber: Frigate's topic layout, and no event lost across a broker restart."""

from __future__ import annotations

import json
import os
import shutil
import threading
from pathlib import Path

import pytest

from shared import messages as m
from shared.procs import ManagedProcess, free_port, visionmesh, wait_for
from tests.conftest import needs_tool
from tests.samples import event

MOSQUITTO = shutil.which("mosquitto") or "/usr/sbin/mosquitto"
pytest.importorskip("paho.mqtt.client", reason="paho-mqtt (the mqtt extra) is not installed")


def _broker(tmp: Path, port: int) -> ManagedProcess:
    conf = tmp / "mosquitto.conf"
    store = tmp / "store"
    store.mkdir(exist_ok=True)
    conf.write_text(
        f"listener {port} 127.0.0.1\nallow_anonymous true\npersistence true\n"
        f"persistence_location {store}/\nautosave_interval 60\n" + ("user root\n" if os.geteuid() == 0 else "")
        # As root mosquitto would switch to its own user, who cannot write below pytest's tmp.
    )
    return ManagedProcess("mosquitto", [MOSQUITTO, "-c", str(conf)], tmp)


class Subscriber:
    """A durable QoS 1 subscriber to everything under ``visionmesh/``, as Home Assistant is."""

    def __init__(self, port: int):
        import paho.mqtt.client as mqtt

        self.messages: list[tuple[str, bytes, bool]] = []
        self.lock = threading.Lock()
        self.connected = threading.Event()
        self.client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id="ha-test", clean_session=False)
        self.client.reconnect_delay_set(0.2, 1)
        self.client.on_connect = lambda c, u, f, reason, p=None: (
            c.subscribe("visionmesh/#", qos=1),
            self.connected.set(),
        )
        self.client.on_message = self._on_message
        self.client.connect_async("127.0.0.1", port, keepalive=5)
        self.client.loop_start()

    def _on_connect(self, client, userdata, flags, reason, properties=None) -> None:
        client.subscribe("visionmesh/#", qos=1)
        self.connected.set()

    def _on_message(self, client, userdata, msg) -> None:
        with self.lock:
            self.messages.append((msg.topic, bytes(msg.payload), bool(msg.retain)))

    def on(self, topic: str) -> list[bytes]:
        with self.lock:
            return [payload for t, payload, _ in self.messages if t == topic]

    def events(self) -> list[dict]:
        return [json.loads(p) for p in self.on("visionmesh/events")]

    def close(self) -> None:
        self.client.disconnect()
        self.client.loop_stop()


@pytest.fixture
def rig(tmp_path):
    needs_tool("mosquitto", package="mosquitto")
    import zenoh

    from shared.zsession import closed_config

    broker_port, zenoh_port = free_port(), free_port()
    procs = [_broker(tmp_path, broker_port)]
    sub = service = session = None
    try:
        sub = Subscriber(broker_port)
        wait_for(sub.connected.is_set, 20, what="the subscriber on mosquitto", procs=procs)
        endpoint = f"tcp/127.0.0.1:{zenoh_port}"
        service = ManagedProcess(
            "mqtt",
            [
                *visionmesh("mqtt", "-l", endpoint, "--no-multicast-scouting", "--broker", f"127.0.0.1:{broker_port}"),
            ],
            tmp_path,
        )
        procs.append(service)
        session = zenoh.open(closed_config(connect=[endpoint]))
        wait_for(lambda: sub.on("visionmesh/available")[-1:] == [b"online"], 30, what="online", procs=procs)
        # Ready (its token) comes after its subscribers are declared: from then on nothing is missed.
        wait_for(lambda: [r for r in session.liveliness().get("vm/svc/mqtt/*", timeout=1.0) if r.ok], 30,
                 what="the service's liveliness token", procs=procs)  # fmt: skip
        yield tmp_path, broker_port, procs, sub, session
    finally:
        if session is not None:
            session.close()
        if sub is not None:
            sub.close()
        for proc in reversed(procs):
            proc.stop()


def _publish(session, ev: m.TrackEvent) -> None:
    session.put(f"vm/{ev.camera_id}/events", m.encode(ev), encoding=m.TrackEvent.wire_encoding())


def test_events_and_counts_arrive_in_frigates_layout(rig):
    _, _, procs, sub, session = rig
    jpeg = b"\xff\xd8\xff\xe0fake-jpeg"
    _publish(session, event("new", 3, stamp_ns=1_000_000_000, thumbnail_jpeg=jpeg))
    wait_for(lambda: sub.on("visionmesh/cam0/person") == [b"1"], 20, what="the count 1", procs=procs)
    _publish(session, event("end", 3, event_id=4, stamp_ns=2_000_000_000, last_seen_ns=2_000_000_000))
    wait_for(lambda: sub.on("visionmesh/cam0/person") == [b"1", b"0"], 20, what="the count back to 0", procs=procs)
    new, end = sub.events()
    assert (new["type"], end["type"]) == ("new", "end")
    assert new["after"]["id"] == end["after"]["id"] == "cam0-t#1-3"
    assert end["before"]["end_time"] is None and end["after"]["end_time"] == 2.0
    assert new["after"]["has_snapshot"] is True and new["after"]["label"] == "person"
    assert sub.on("visionmesh/cam0/person/snapshot") == [jpeg]


def test_a_broker_restart_loses_no_event_at_qos_1(rig):
    tmp, port, procs, sub, session = rig
    for i in range(5):
        _publish(session, event("new", i, event_id=i))
    wait_for(lambda: len(sub.events()) == 5, 20, what="5 events before the restart", procs=procs)
    procs[0].stop()  # mosquitto saves its durable sessions on SIGTERM
    for i in range(5, 25):
        _publish(session, event("new", i, event_id=i))
    wait_for(lambda: "lost the MQTT broker" in procs[1].log(), 20, what="the service to notice", procs=procs[1:])
    procs[0] = _broker(tmp, port)
    wait_for(lambda: len({e["after"]["id"] for e in sub.events()}) == 25, 60, what="all 25 events", procs=procs)
    ids = {e["after"]["id"] for e in sub.events()}
    assert ids == {f"cam0-t#1-{i}" for i in range(25)}


def test_zone_events_and_zone_counts_arrive(rig):
    _, _, procs, sub, session = rig

    def zone(kind: str, track_id: int, event_id: int) -> None:
        ev = m.ZoneEvent(camera_id="cam0", tracker="t#1", kind=kind, zone="bay", track_id=track_id,
                         label="person", seq=event_id, stamp_ns=event_id)  # fmt: skip
        session.put("vm/cam0/zones", m.encode(ev), encoding=m.ZoneEvent.wire_encoding())

    zone("enter", 1, 1)
    zone("enter", 2, 2)
    zone("exit", 1, 3)
    wait_for(lambda: sub.on("visionmesh/bay/person") == [b"1", b"2", b"1"], 20, what="the zone's counts", procs=procs)
    kinds = [json.loads(p)["kind"] for p in sub.on("visionmesh/zones")]
    assert kinds == ["enter", "enter", "exit"]
