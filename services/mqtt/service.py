"""``visionmesh mqtt``: events and counts to an MQTT broker in Frigate's topic layout.

    visionmesh mqtt --broker 127.0.0.1:1883 -e tcp/127.0.0.1:7447

A thin shell: a Zenoh subscriber on the tracker's events (and zone events) feeds a FIFO; one
worker maps each message to publications (frigate.py) and hands them to paho-mqtt at QoS 1.
paho keeps every QoS 1 message until the broker acknowledges it and queues new ones while the
broker is away, so a broker restart loses no event. The will message marks the service
``offline`` when it dies.
"""

from __future__ import annotations

import logging
import queue
import time
from typing import Annotated, Any

import zenoh
from msgspec import Meta

from services.mqtt.frigate import FrigateLayout, Publication
from shared import messages as m
from shared.service import Service, serve
from shared.settings import CommonSettings, UsageError, add_flags, load

log = logging.getLogger("visionmesh.mqtt")
INBOX_MAX = 10_000
"""Messages waiting for the worker; beyond that they are dropped and counted (the broker's
own queue in paho is unbounded, so this is the one place a backlog is cut)."""


class MqttSettings(CommonSettings, kw_only=True, forbid_unknown_fields=True):
    broker: Annotated[str, Meta(description="MQTT broker HOST:PORT")] = "127.0.0.1:1883"
    topic_prefix: Annotated[str, Meta(description="first topic level (Frigate's is 'frigate')")] = "visionmesh"
    client_id: Annotated[str, Meta(description="MQTT client id (default: the instance name)")] = ""
    username: Annotated[str, Meta(description="broker user name (empty: none)")] = ""
    password: Annotated[str, Meta(description="broker password")] = ""
    qos: Annotated[int, Meta(description="QoS of events and counts", ge=0, le=2)] = 1
    cameras: Annotated[list[str], Meta(description="camera ids to forward (default: all)")] = []


def broker_address(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise UsageError(f"invalid setting broker: {text!r}, expected HOST:PORT")
    return host, int(port)


class MqttBridge:
    """The broker side: a paho client that reconnects by itself and never drops a QoS 1 message."""

    def __init__(self, s: MqttSettings, client_id: str, layout: FrigateLayout):
        import paho.mqtt.client as mqtt

        self.host, self.port = broker_address(s.broker)
        self.qos, self.layout, self.connected = s.qos, layout, False
        self.client = mqtt.Client(
            mqtt.CallbackAPIVersion.VERSION2, client_id=client_id, clean_session=False, reconnect_on_failure=True
        )
        if s.username:
            self.client.username_pw_set(s.username, s.password or None)
        self.client.max_queued_messages_set(0)  # unbounded: nothing is dropped while away
        self.client.reconnect_delay_set(min_delay=1, max_delay=2)
        topic, payload, retain = layout.availability(False)
        self.client.will_set(topic, payload, qos=1, retain=retain)
        self.client.on_connect = self._on_connect
        self.client.on_disconnect = self._on_disconnect

    def start(self) -> None:
        self.client.connect_async(self.host, self.port, keepalive=10)
        self.client.loop_start()

    def publish(self, pubs: list[Publication]) -> None:
        for topic, payload, retain in pubs:
            self.client.publish(topic, payload, qos=self.qos, retain=retain)

    def pending(self) -> int:
        """Messages paho still holds: queued while away, or sent and not yet acknowledged."""
        return len(getattr(self.client, "_out_messages", {}))

    def stop(self) -> None:
        topic, payload, retain = self.layout.availability(False)
        info = self.client.publish(topic, payload, qos=1, retain=retain)
        if self.connected:
            info.wait_for_publish(timeout=2.0)
        self.client.disconnect()
        self.client.loop_stop()

    def _on_connect(self, client: Any, userdata: Any, flags: Any, reason: Any, properties: Any = None) -> None:
        self.connected = not reason.is_failure
        if self.connected:
            log.info("connected to the MQTT broker %s:%d", self.host, self.port)
            self.publish([self.layout.availability(True)])

    def _on_disconnect(self, client: Any, userdata: Any, flags: Any, reason: Any, properties: Any = None) -> None:
        if self.connected:
            log.warning("lost the MQTT broker %s:%d (%s); reconnecting", self.host, self.port, reason)
        self.connected = False


class MqttService:
    def __init__(self, session: zenoh.Session, s: MqttSettings):
        self.s = s
        self.svc = Service(session, "mqtt", s)
        self.layout = FrigateLayout(prefix=s.topic_prefix)
        self.bridge = MqttBridge(s, s.client_id or self.svc.instance, self.layout)
        self.inbox: queue.Queue[tuple[str, zenoh.Sample]] = queue.Queue(maxsize=INBOX_MAX)
        k = self.svc.keys
        self._subs = [
            session.declare_subscriber(k.events("*"), lambda smp: self._put("event", smp)),
            session.declare_subscriber(k.zones("*"), lambda smp: self._put("zone", smp)),
        ]

    def _put(self, kind: str, sample: zenoh.Sample) -> None:
        try:
            self.inbox.put_nowait((kind, sample))
        except queue.Full:
            self.svc.counters["dropped_backlog"] += 1

    def _step(self) -> None:
        try:
            kind, sample = self.inbox.get(timeout=0.25)
        except queue.Empty:
            return
        if kind == "event":
            ev = self.svc.decode(sample, m.TrackEvent)
            if ev is None or (self.s.cameras and ev.camera_id not in self.s.cameras):
                return
            self.bridge.publish(self.layout.event(ev))
            self.svc.counters["events_forwarded"] += 1
        else:
            self._zone(sample)

    def _zone(self, sample: zenoh.Sample) -> None:
        ev = self.svc.decode(sample, m.ZoneEvent)
        if ev is None or (self.s.cameras and ev.camera_id not in self.s.cameras):
            return
        self.bridge.publish(self.layout.zone_event(ev))
        self.svc.counters["zone_events_forwarded"] += 1

    def run(self) -> int:
        self.bridge.start()
        self.svc.info["broker"] = self.s.broker
        self.svc.ready()
        worker = self.svc.worker("forward", self._step)
        while not self.svc.stop_event.wait(0.5):
            self.svc.gauges["broker_connected"] = float(self.bridge.connected)
            self.svc.gauges["mqtt_pending"] = float(self.bridge.pending())
            self.svc.gauges["inbox"] = float(self.inbox.qsize())
        worker.join(timeout=2)
        deadline = time.monotonic() + 2.0  # what the tracker already sent still goes out
        while not self.inbox.empty() and time.monotonic() < deadline:
            self._step()
        return 0

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self.bridge.stop()
        self.svc.close()


def add_arguments(parser) -> None:
    add_flags(parser, MqttSettings)


def main(args) -> int:
    s = load(MqttSettings, "mqtt", args)
    broker_address(s.broker)
    try:
        import paho.mqtt.client  # noqa: F401
    except ImportError:
        raise UsageError("visionmesh mqtt needs paho-mqtt: pip install 'visionmesh[mqtt]'") from None
    return serve(s, lambda session: MqttService(session, s))
