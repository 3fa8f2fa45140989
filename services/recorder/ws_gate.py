"""The Foxglove server's front door: a WebSocket relay in front of foxglove-sdk's server.

foxglove-sdk 0.30 accepts only the ``foxglove.sdk.v1`` subprotocol and answers HTTP 400 to a
client that offers only ``foxglove.websocket.v1`` (Lichtblick, older Foxglove Studio, the
ws-protocol libraries), though the two are the same protocol under two names (Foxglove's own
stance; Lichtblick added the new name as an alias). And it does whatever a client's frame asks:
one ``subscribe`` naming 20,000 unknown channels locked new clients out for 52.7 s (#26).

So the SDK server listens on loopback on a free port, and this gate listens where the user asked:
it accepts either name, opens one upstream connection per client with ``foxglove.sdk.v1``, and
relays the frames both ways. Every client frame goes through ``ws_filter.ClientFilter`` (the one
validation boundary; rejections counted as ``rejected.ws.<reason>`` in the service's Status and
logged at a limited rate); frames are at most ``Limits.max_message_bytes`` and clients at most
``Limits.max_clients`` (``rejected.ws.too_many_clients``, HTTP 503). Server frames pass as they
are; a slow client holds its own upstream connection back, and foxglove-sdk then drops that
client's oldest data messages (its per-client backlog), nobody else's.
"""

from __future__ import annotations

import asyncio
import threading
from http import HTTPStatus

from services.recorder.ws_filter import ClientFilter, Limits

SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
UPSTREAM_SUBPROTOCOL = "foxglove.sdk.v1"
CLOSE_TOO_BIG = 1009


class WsGate:
    def __init__(self, svc, host: str, port: int, upstream_port: int, limits: Limits | None = None):
        try:
            import websockets  # noqa: F401  the gate's one library
        except ImportError:
            from shared.settings import UsageError

            raise UsageError("visionmesh foxglove needs the websockets package: pip install websockets") from None
        self.svc = svc
        self.host, self.port = host, port
        self.upstream = f"ws://127.0.0.1:{upstream_port}"
        self.limits = limits or Limits()
        self.clients = 0
        self._loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self._stop: asyncio.Event | None = None
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="ws-gate", daemon=True)

    # -- lifecycle -----------------------------------------------------------------------------
    def start(self, timeout_s: float = 10.0) -> int:
        """Listen; the port listened on (a free one for port 0). OSError if it cannot bind."""
        self._thread.start()
        self._ready.wait(timeout_s)
        if self._error is not None:
            raise OSError(str(self._error))
        return self.port

    def _run(self) -> None:
        asyncio.set_event_loop(self._loop)
        try:
            self._loop.run_until_complete(self._serve())
        except BaseException as exc:  # noqa: BLE001  reported to start(), which raises it
            self._error = exc
            self._ready.set()

    async def _serve(self) -> None:
        from websockets.asyncio.server import serve
        from websockets.typing import Subprotocol

        self._stop = asyncio.Event()
        async with serve(
            self._relay,
            self.host,
            self.port,
            subprotocols=[Subprotocol(p) for p in SUBPROTOCOLS],
            process_request=self._admit,
            max_size=self.limits.max_message_bytes,
            compression=None,
        ) as server:
            self.port = next(iter(server.sockets)).getsockname()[1]
            self._ready.set()
            await self._stop.wait()

    def stop(self) -> None:
        if self._stop is not None and self._loop.is_running():
            self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(5)

    # -- one client ------------------------------------------------------------------------------
    def _admit(self, connection, request):
        """Refuse a client beyond ``max_clients`` before the handshake (HTTP 503)."""
        if self.clients >= self.limits.max_clients:
            self._count({"too_many_clients": 1})
            return connection.respond(HTTPStatus.SERVICE_UNAVAILABLE, "too many Foxglove clients\n")
        return None

    async def _relay(self, client) -> None:
        from websockets.asyncio.client import connect
        from websockets.exceptions import ConnectionClosed, InvalidHandshake
        from websockets.typing import Subprotocol

        self.clients += 1
        self.svc.gauges["ws_clients"] = self.clients
        flt = ClientFilter(self.limits)
        try:
            async with connect(
                self.upstream,
                subprotocols=[Subprotocol(UPSTREAM_SUBPROTOCOL)],
                max_size=None,
                compression=None,
                open_timeout=10,
            ) as server:
                tasks = {
                    asyncio.ensure_future(self._downstream(server, client, flt)),
                    asyncio.ensure_future(self._upstream(client, server, flt)),
                }
                _, pending = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
                for task in pending:
                    task.cancel()
        except (OSError, TimeoutError, InvalidHandshake) as exc:
            self.svc.warn.warning("ws:upstream", f"Foxglove server unreachable for a client: {exc!r}")
        except ConnectionClosed:
            pass
        finally:
            self.clients -= 1
            self.svc.gauges["ws_clients"] = self.clients

    async def _downstream(self, server, client, flt: ClientFilter) -> None:
        from websockets.exceptions import ConnectionClosed

        try:
            async for frame in server:
                if isinstance(frame, str):
                    flt.from_server(frame)
                await client.send(frame)
        except ConnectionClosed:
            pass
        await client.close()

    async def _upstream(self, client, server, flt: ClientFilter) -> None:
        from websockets.exceptions import ConnectionClosed

        try:
            async for frame in client:
                forward = flt.from_client(frame)
                if flt.rejected:
                    self._count(flt.rejected)
                    flt.rejected.clear()
                if forward is not None:
                    await server.send(forward)
        except ConnectionClosed as exc:
            if exc.sent is not None and exc.sent.code == CLOSE_TOO_BIG:  # the frame over max_size
                self._count({"too_large": 1})
        await server.close()

    def _count(self, rejected) -> None:
        for reason, n in rejected.items():
            self.svc.counters[f"rejected.ws.{reason}"] += n
            self.svc.warn.warning(f"ws:{reason}", f"Foxglove client frame rejected: {reason} ({n})")
