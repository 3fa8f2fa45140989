"""``visionmesh foxglove`` speaks the Foxglove WebSocket protocol: a client that subscribes gets
the image and the annotations, and both decode with the schema the server advertised."""

from __future__ import annotations

import asyncio
import json
import struct
import threading
import time

import cv2
import numpy as np
import pytest
import zenoh
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from shared import messages as m
from tests import samples
from tests.harness import free_port

websockets = pytest.importorskip("websockets")

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
"""foxglove-sdk 0.30 names the protocol ``foxglove.sdk.v1`` (formerly ``foxglove.websocket.v1``)."""
WANTED = ("/cam0/image_raw/compressed", "/cam0/annotations")
BOX = [100.0, 80.0, 260.0, 300.0]


def publish_pipeline(session: zenoh.Session, stop: threading.Event) -> None:
    """A camera and a tracker stand-in: one frame and its tracks every 100 ms."""
    frames = session.declare_publisher("vm/cam0/frame", encoding=zenoh.Encoding(m.Frame.wire_encoding()))
    tracks = session.declare_publisher("vm/cam0/tracks", encoding=zenoh.Encoding(m.Tracks.wire_encoding()))
    img = np.zeros((240, 320, 3), np.uint8)
    cv2.rectangle(img, (100, 80), (260, 300), (0, 200, 255), -1)
    seq = 0
    while not stop.wait(0.1):
        stamp = time.time_ns()
        frames.put(m.encode(samples.bgr_frame(img, seq=seq, stamp_ns=stamp)))
        result = samples.tracks(
            [samples.track(7, BOX)],
            seq=seq,
            stamp_ns=stamp,
            detections_publish_ns=stamp,
            tracking_ms=0.1,
            publish_ns=stamp,
        )
        tracks.put(m.encode(result))
        seq += 1


async def receive(url: str, timeout: float) -> tuple[dict, dict, dict]:
    """{topic: advertised channel} and {topic: [payloads]} of the WANTED topics (a few each), and
    {topic: channel} of every advertised one."""
    channels: dict[str, dict] = {}
    payloads: dict[str, list[bytes]] = {}
    subscribed: dict[int, str] = {}
    everything: dict[str, dict] = {}
    async with websockets.connect(url, subprotocols=SUBPROTOCOLS, max_size=None) as ws:
        assert ws.subprotocol in SUBPROTOCOLS
        deadline = time.monotonic() + timeout
        while (len(payloads) < len(WANTED) or min(map(len, payloads.values())) < 5) and (time.monotonic() < deadline):
            try:
                raw = await asyncio.wait_for(ws.recv(), timeout=1.0)
            except TimeoutError:
                continue
            if isinstance(raw, str):
                msg = json.loads(raw)
                if msg["op"] == "status" and "Unknown channel ID" in msg["message"]:
                    # The server may say an advertised channel is unknown if the subscription
                    # comes right away (foxglove-sdk 0.30): ask again.
                    await asyncio.sleep(0.2)
                    cid = int(msg["message"].rsplit(":", 1)[1])
                    await ws.send(
                        json.dumps(
                            {
                                "op": "subscribe",
                                "subscriptions": [
                                    {"id": sid, "channelId": cid}
                                    for sid, t in subscribed.items()
                                    if channels[t]["id"] == cid
                                ],
                            }
                        )
                    )
                elif msg["op"] == "advertise":
                    everything.update({c["topic"]: c for c in msg["channels"]})
                    new = [c for c in msg["channels"] if c["topic"] in WANTED and c["topic"] not in channels]
                    for c in new:
                        channels[c["topic"]] = c
                        subscribed[len(subscribed) + 1] = c["topic"]
                    if new:
                        await ws.send(
                            json.dumps(
                                {
                                    "op": "subscribe",
                                    "subscriptions": [
                                        {"id": sid, "channelId": channels[t]["id"]}
                                        for sid, t in subscribed.items()
                                        if t in {c["topic"] for c in new}
                                    ],
                                }
                            )
                        )
            elif raw[0] == 0x01:  # message data: opcode, subscription id, log time, payload
                sid, _ = struct.unpack_from("<IQ", raw, 1)
                payloads.setdefault(subscribed[sid], []).append(raw[13:])
    return channels, payloads, everything


def test_a_websocket_client_receives_image_and_annotations(mesh, tmp_path):
    port = free_port()
    server = mesh.start("foxglove", "foxglove", "--port", str(port))
    mesh.wait_ready("tool", "*", proc=server)
    stop = threading.Event()
    publisher = threading.Thread(target=publish_pipeline, args=(mesh.session, stop), daemon=True)
    publisher.start()
    try:
        channels, payloads, everything = asyncio.run(receive(f"ws://127.0.0.1:{port}", timeout=30))
    finally:
        stop.set()
        publisher.join(5)
    assert set(payloads) == set(WANTED), (channels.keys(), server.log()[-2000:])
    stats = [c for t, c in everything.items() if t.startswith("/stats/")]
    assert stats, everything.keys()
    for c in stats:  # the protocol needs a JSON Schema for JSON channels (a file does not)
        assert (c["encoding"], c["schemaEncoding"]) == ("json", "jsonschema")
        assert json.loads(c["schema"])["type"] == "object"
    store = get_typestore(Stores.EMPTY)
    for c in channels.values():
        assert (c["encoding"], c["schemaEncoding"]) == ("cdr", "ros2msg")
        store.register(get_types_from_msg(c["schema"], c["schemaName"]))

    def stamp(t) -> int:
        return t.sec * 1_000_000_000 + t.nanosec

    images = {}
    for payload in payloads[WANTED[0]]:
        image = store.deserialize_cdr(payload, channels[WANTED[0]]["schemaName"])
        pixels = cv2.imdecode(np.frombuffer(image.data, np.uint8), cv2.IMREAD_COLOR)
        assert image.format == "jpeg" and pixels.shape == (240, 320, 3)
        images[stamp(image.header.stamp)] = image
    matched = 0
    for payload in payloads[WANTED[1]]:
        ann = store.deserialize_cdr(payload, channels[WANTED[1]]["schemaName"])
        corners = [(p.x, p.y) for p in ann.points[0].points]
        assert corners == [(100.0, 80.0), (260.0, 80.0), (260.0, 300.0), (100.0, 300.0)]
        matched += stamp(ann.points[0].timestamp) in images
    assert matched, "an annotation is stamped like the image it belongs to"
