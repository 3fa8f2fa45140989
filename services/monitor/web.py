"""The monitor's HTTP side (aiohttp, in its own thread): live page, JSON, Prometheus, health."""
from __future__ import annotations

import asyncio
import base64
import json
import threading
from pathlib import Path

from aiohttp import web

from services.monitor.metrics import CONTENT_TYPE_LATEST

PAGE = Path(__file__).with_name("page.html")


class WebServer:
    """``monitor`` gives ``snapshot()``, ``latest_jpeg(camera)``, ``recent_events()``, ``metrics``."""

    def __init__(self, monitor, host: str, port: int):
        self.monitor = monitor
        self.host, self.port = host, port
        self._loop = asyncio.new_event_loop()
        self._runner: web.AppRunner | None = None
        self._thread = threading.Thread(target=self._loop.run_forever, name="http", daemon=True)

    def app(self) -> web.Application:
        app = web.Application()
        app.router.add_get("/", self.page)
        app.router.add_get("/healthz", self.healthz)
        app.router.add_get("/metrics", self.metrics)
        app.router.add_get("/api/stats", self.stats)
        app.router.add_get("/api/events", self.events)
        app.router.add_get("/api/frame/{camera}.jpg", self.frame)
        return app

    def start(self) -> None:
        """Bind now, so a taken port fails at start with a clear error."""
        async def setup():
            self._runner = web.AppRunner(self.app(), access_log=None)
            await self._runner.setup()
            site = web.TCPSite(self._runner, self.host, self.port)
            await site.start()
        self._thread.start()
        asyncio.run_coroutine_threadsafe(setup(), self._loop).result(timeout=10)

    def stop(self) -> None:
        if self._runner is not None:
            asyncio.run_coroutine_threadsafe(self._runner.cleanup(), self._loop).result(timeout=5)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(timeout=5)

    async def page(self, _request) -> web.Response:
        return web.Response(text=PAGE.read_text(), content_type="text/html")

    async def healthz(self, _request) -> web.Response:
        return web.json_response({"status": "ok"})

    async def metrics(self, _request) -> web.Response:
        body = self.monitor.metrics.exposition()
        return web.Response(body=body, headers={"Content-Type": CONTENT_TYPE_LATEST})

    async def stats(self, _request) -> web.Response:
        return web.Response(text=json.dumps(self.monitor.snapshot()), content_type="application/json")

    async def events(self, _request) -> web.Response:
        out = []
        for ev in self.monitor.recent_events():
            record = {k: getattr(ev, k) for k in ("camera_id", "kind", "track_id", "label", "best_score",
                                                  "frames_seen", "first_seen_ns", "last_seen_ns", "event_id")}
            record["thumbnail"] = base64.b64encode(ev.thumbnail_jpeg).decode() if ev.thumbnail_jpeg else ""
            out.append(record)
        return web.json_response(out)

    async def frame(self, request) -> web.Response:
        jpeg = self.monitor.latest_jpeg(request.match_info["camera"])
        if jpeg is None:
            raise web.HTTPNotFound(text="no frame yet")
        return web.Response(body=jpeg, content_type="image/jpeg", headers={"Cache-Control": "no-store"})
