"""``visionmesh foxglove`` with real WebSocket clients (the ``websockets`` package): a client that
offers only ``foxglove.websocket.v1`` (Lichtblick, older Foxglove Studio, the ws-protocol
libraries) and one that offers only ``foxglove.sdk.v1`` both connect, subscribe and get data;
one that offers neither gets HTTP 400. Hostile frames are refused and counted
(``rejected.ws.<reason>`` in the server's Status) while the server goes on: a ``subscribe``
naming 20,000 unknown channels is refused whole and a new client connects right after; an
oversized frame closes only its own connection."""

from __future__ import annotations

import asyncio
import json
import struct

import pytest

from shared.procs import wait_for
from tests.harness import free_port

websockets = pytest.importorskip("websockets")

from websockets.asyncio.client import connect  # noqa: E402
from websockets.exceptions import ConnectionClosed, InvalidStatus  # noqa: E402
from websockets.typing import Subprotocol  # noqa: E402

INSTANCE = "fox"


@pytest.fixture
def server(mesh):
    port = free_port()
    proc = mesh.start("foxglove", "foxglove", "--port", str(port), "--instance", INSTANCE)
    mesh.wait_ready("tool", INSTANCE, proc=proc)
    yield f"ws://127.0.0.1:{port}", proc


async def first_channel(ws, timeout: float = 20.0) -> dict:
    """The first channel the server advertises (its own /stats channel comes within a second)."""
    async with asyncio.timeout(timeout):
        while True:
            msg = await ws.recv()
            if isinstance(msg, str) and json.loads(msg)["op"] == "advertise":
                channels = json.loads(msg)["channels"]
                if channels:
                    return channels[0]


async def one_message(ws, channel: dict, sid: int = 1, timeout: float = 20.0) -> tuple[int, bytes]:
    """Subscribe to ``channel`` and return the first message data (subscription id, payload)."""
    await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": sid, "channelId": channel["id"]}]}))
    async with asyncio.timeout(timeout):
        while True:
            msg = await ws.recv()
            if isinstance(msg, bytes) and msg[0] == 0x01:
                got_sid, _log_time = struct.unpack_from("<IQ", msg, 1)
                return got_sid, msg[13:]


async def session_with(url: str, subprotocol: str) -> tuple[str | None, dict, bytes]:
    async with connect(url, subprotocols=[Subprotocol(subprotocol)], max_size=None) as ws:
        info = json.loads(await ws.recv())
        assert info["op"] == "serverInfo", info
        channel = await first_channel(ws)
        sid, payload = await one_message(ws, channel)
        assert sid == 1
        return ws.subprotocol, channel, payload


@pytest.mark.parametrize("subprotocol", ["foxglove.websocket.v1", "foxglove.sdk.v1"])
def test_a_client_of_either_protocol_name_connects_and_gets_data(server, subprotocol):
    url, _ = server
    chosen, channel, payload = asyncio.run(session_with(url, subprotocol))
    assert chosen == subprotocol
    assert channel["topic"].startswith("/stats/") and channel["encoding"] == "json"
    assert "state" in json.loads(payload)


def test_a_client_offering_no_foxglove_protocol_is_refused(server):
    url, _ = server

    async def attempt():
        async with connect(url, subprotocols=[Subprotocol("something.else")]):
            pass

    with pytest.raises(InvalidStatus) as refused:
        asyncio.run(attempt())
    assert refused.value.response.status_code == 400


def counters(mesh) -> dict:
    return mesh.stats("tool", INSTANCE).counters


def test_a_20000_channel_subscribe_is_refused_and_new_clients_connect_right_after(mesh, server):
    url, proc = server
    huge = {"op": "subscribe", "subscriptions": [{"id": i, "channelId": 100_000 + i} for i in range(20_000)]}
    some_unknown = {"op": "subscribe", "subscriptions": [{"id": i, "channelId": 100_000 + i} for i in range(500)]}

    async def attack_then_connect() -> bytes:
        async with connect(url, subprotocols=[Subprotocol("foxglove.websocket.v1")], max_size=None) as attacker:
            await attacker.recv()  # serverInfo
            await attacker.send(json.dumps(huge))
            await attacker.send(json.dumps(some_unknown))  # within the limit: each unknown one dropped
            await attacker.send(b"\x01\x00\x00\x00")  # client publishing is not offered
            await attacker.send("{not json")
            async with asyncio.timeout(10):  # a new client right after: not locked out
                async with connect(url, subprotocols=[Subprotocol("foxglove.sdk.v1")], max_size=None) as newcomer:
                    assert json.loads(await newcomer.recv())["op"] == "serverInfo"
            channel = await first_channel(attacker)  # the attacker's own connection still works
            _, payload = await one_message(attacker, channel, sid=999_999)
            return payload

    assert "state" in json.loads(asyncio.run(attack_then_connect()))
    want = {
        "rejected.ws.too_many_subscriptions": 1,
        "rejected.ws.unknown_channel": 500,
        "rejected.ws.binary": 1,
        "rejected.ws.bad_json": 1,
    }
    wait_for(lambda: all(counters(mesh).get(k, 0) >= v for k, v in want.items()), 10, what="the rejections counted")
    got = counters(mesh)
    assert {k: got.get(k, 0) for k in want} == want
    assert proc.popen.poll() is None, "the server goes on"


def test_an_oversized_frame_closes_only_its_own_connection(mesh, server):
    url, proc = server

    async def oversized_then_other() -> str:
        async with connect(url, subprotocols=[Subprotocol("foxglove.sdk.v1")], max_size=None) as other:
            await other.recv()
            async with connect(url, subprotocols=[Subprotocol("foxglove.sdk.v1")], max_size=None) as big:
                await big.recv()
                await big.send("x" * (2 << 20))
                with pytest.raises(ConnectionClosed):
                    async with asyncio.timeout(10):
                        while True:
                            await big.recv()
                assert big.close_code == 1009
            channel = await first_channel(other)
            _, payload = await one_message(other, channel)
            return payload.decode()

    assert "state" in json.loads(asyncio.run(oversized_then_other()))
    wait_for(lambda: counters(mesh).get("rejected.ws.too_large", 0) == 1, 10, what="the oversized frame counted")
    assert proc.popen.poll() is None
