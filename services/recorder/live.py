"""``visionmesh foxglove``: the pipeline live in Foxglove, over the Foxglove WebSocket protocol.

The same ROS 2 and JSON channels as a recording (``convert.Mirror``; not the exact msgpack
ones, which Foxglove cannot decode), served by foxglove-sdk: open Foxglove,
"Open connection", ``ws://127.0.0.1:8765``, and add an Image panel on ``/cam0/image_raw``
(annotations ``/cam0/annotations``) and a Plot panel on ``/stats/...`` fields. No extension is
needed. The SDK only sends a channel to the clients that subscribed to it; frames are converted
only while some client watches an image channel.

Clients connect to ``ws_gate.WsGate``, which accepts both names of the protocol
(``foxglove.sdk.v1`` and ``foxglove.websocket.v1``), bounds what each client frame may cost
(``ws_filter.py``) and relays to the SDK's server on a loopback port.
"""

from __future__ import annotations

import os
from typing import Annotated, Literal

import foxglove
import msgspec
import zenoh
from msgspec import Meta

from services.recorder.convert import Images, Mirror
from services.recorder.tap import Tap
from services.recorder.ws_filter import Limits
from services.recorder.ws_gate import WsGate
from shared import messages as m
from shared.service import Service, serve
from shared.settings import CommonSettings, UsageError, add_flags, load


class FoxgloveSettings(CommonSettings, kw_only=True, forbid_unknown_fields=True):
    host: Annotated[str, Meta(description="address the WebSocket server binds to")] = "127.0.0.1"
    port: Annotated[int, Meta(description="WebSocket port (0: any free one, logged)", ge=0, le=65535)] = 8765
    keys: Annotated[list[str], Meta(description="key expressions to serve (default: <prefix>/**)")] = []  # noqa: RUF012
    images: Annotated[
        Images,
        Meta(description="frames as served: raw, jpeg (smaller, for remote viewers), auto (lossless raw) or none"),
    ] = "jpeg"
    jpeg_quality: Annotated[int, Meta(description="JPEG quality for --images jpeg", ge=1, le=100)] = 80
    queue: Annotated[
        int, Meta(description="messages waiting for conversion before new ones are dropped (counted)", ge=1)
    ] = 64
    max_clients: Annotated[int, Meta(description="WebSocket clients at once (more: HTTP 503)", ge=1, le=1024)] = 32
    max_subscriptions: Annotated[
        int, Meta(description="channels one client may subscribe to (per message and in all)", ge=1, le=65536)
    ] = 1024
    ros_distro: Annotated[
        Literal["humble", "jazzy", "kilted", "rolling"], Meta(description="ROS 2 message definitions")
    ] = "jazzy"


class LiveMirror(Mirror):
    """A Mirror that skips converting a frame nobody watches: the JPEG encode is the costly part.
    Likewise a depth frame (``/<cam>/depth/image_raw``), a copy of its pixels."""

    def handle(self, key: str, encoding: str, payload: bytes, recv_ns: int) -> None:
        kind = m.type_for_encoding(encoding)
        if kind is m.Frame and not self._frame_watched(key):
            return
        if kind is m.DepthFrame and not self._watched(f"/{key.split('/')[-2]}/depth/image_raw"):
            return
        super().handle(key, encoding, payload, recv_ns)

    def _watched(self, topic: str) -> bool:
        channel = self.channels.get(topic)
        return channel is None or channel.has_sinks()

    def _frame_watched(self, key: str) -> bool:
        parts = key.split("/")  # <prefix>/<cam>/frame[/<consumer>]
        camera = parts[parts.index("frame") - 1] if "frame" in parts[1:] else ""
        watched = [c for t, c in self.channels.items() if t.startswith(f"/{camera}/image_raw")]
        return not watched or any(c.has_sinks() for c in watched)


class FoxgloveBridge:
    def __init__(self, session: zenoh.Session, s: FoxgloveSettings):
        self.s = s
        self.ctx = foxglove.Context()
        try:  # loopback only: clients come through the gate
            self.server = foxglove.start_server(name="visionmesh", host="127.0.0.1", port=0, context=self.ctx)
        except Exception as exc:  # noqa: BLE001  foxglove raises its own error types
            raise UsageError(f"cannot start the Foxglove server: {exc}") from None
        self.svc = Service(
            session, "tool", msgspec.structs.replace(s, instance=s.instance or f"foxglove-{os.getpid()}")
        )
        limits = Limits(max_clients=s.max_clients, max_subscriptions=s.max_subscriptions)
        self.gate = WsGate(self.svc, s.host, s.port, self.server.port, limits)
        try:
            port = self.gate.start()
        except OSError as exc:
            self.server.stop()
            self.svc.close()
            raise UsageError(f"cannot serve on {s.host}:{s.port}: {exc}") from None
        self.mirror = LiveMirror(self.ctx, s.images, s.jpeg_quality, s.ros_distro, json_channels=True)
        self.url = f"ws://{s.host}:{port}"
        self.svc.info.update(url=self.url)
        self.tap = Tap(self.svc, s.keys or [f"{s.prefix}/**"], self._convert, s.queue)

    def _convert(self, key: str, encoding: str, payload: bytes, recv_ns: int) -> None:
        self.mirror.handle(key, encoding, payload, recv_ns)
        self.mirror.count_into(self.svc.counters)

    def run(self) -> int:
        self.svc.ready()
        self.svc.log.info("Foxglove: open a connection to %s", self.url)
        print(f"visionmesh foxglove: serving {self.url}", flush=True)
        while not self.svc.stop_event.wait(1.0):
            self.svc.gauges["clients_channels"] = sum(c.has_sinks() for c in self.mirror.channels.values())
        return 0

    def close(self) -> None:
        self.tap.close(drain_timeout_s=2.0)
        self.gate.stop()
        self.server.stop()
        self.svc.close()


def add_arguments(parser) -> None:
    add_flags(parser, FoxgloveSettings)


def main(args) -> int:
    s = load(FoxgloveSettings, "foxglove", args)
    return serve(s, lambda session: FoxgloveBridge(session, s))
