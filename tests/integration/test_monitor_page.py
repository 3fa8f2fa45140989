"""The live page in a real headless Chromium: frames update, the stats appear, a screenshot is kept."""

import re
import subprocess
import urllib.request

from shared.procs import wait_for
from tests.conftest import needs_tool
from tests.harness import REPO, free_port
from tests.helpers_up import QUIET, camera_stats, on_assets, start_up

CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
ARTIFACTS = REPO / "artifacts"


def chromium() -> str:
    return needs_tool("chromium", "chromium-browser", package="chromium")


def browse(url: str, profile, *extra: str) -> str:
    out = subprocess.run(
        [chromium(), *CHROMIUM_FLAGS, f"--user-data-dir={profile}", *extra, url],
        check=False,
        capture_output=True,
        text=True,
        timeout=60,
    )
    return out.stdout


def test_live_page_shows_updating_frames_and_stats(shared_data, tmp_path):
    port = free_port()
    up = start_up(tmp_path, *on_assets(shared_data), "--http", f"127.0.0.1:{port}", *QUIET)
    url = f"http://127.0.0.1:{port}/"
    try:

        def drawn_and_counted() -> bool:
            try:
                urllib.request.urlopen(url + "api/frame/cam0.jpg", timeout=1).read()
            except OSError:
                return False
            return bool(camera_stats(url.rstrip("/")).get("unique", {}).get("person"))

        wait_for(drawn_and_counted, 90, 0.5, what="a frame drawn and a person counted")
        dom = browse(url, tmp_path / "profile1", "--virtual-time-budget=6000", "--dump-dom")
        shown = [int(n) for n in re.findall(r"frames shown: (\d+)", dom)]
        print(f"frames the page loaded in 6 s of page time: {shown}")
        assert shown and shown[0] >= 3, dom[:2000]
        for expected in (
            'data-ready="1"',
            "<td>tracks</td>",
            "unique person",
            "<td>detector-0</td>",
            'class="up">ready',
        ):
            assert expected in dom, expected
        # Plots drawn by the page from the stats it polled: fps, latency and counts, several points.
        charts = re.findall(r'<svg class="chart"[^>]*data-series="([^"]+)"', dom)
        assert charts == ["frame,detections,tracks", "p50,p95", "active,unique"], dom[:3000]
        lines = re.findall(r'<polyline points="([^"]*)"', dom)
        assert lines and all(len(points.split()) >= 3 for points in lines), lines
        # No depth here: no track has a position, so the top-down plot stays hidden.
        assert '<section id="space-section" hidden="">' in dom and 'class="topdown"' not in dom
        # The event timeline: thumbnails, a mark per event, and search by label (?label= fills it).
        assert 'class="event" data-label="person"><img src="data:image/jpeg;base64,' in dom
        assert 'class="mark"' in dom and re.search(r"\d+ events</span>", dom)
        none = browse(url + "?label=car", tmp_path / "profile3", "--virtual-time-budget=3000", "--dump-dom")
        assert re.search(r'0 of \d+ events match "car"', none) and 'class="event"' not in none
        ARTIFACTS.mkdir(exist_ok=True)
        shot = ARTIFACTS / "monitor_page.png"
        browse(
            url, tmp_path / "profile2", "--virtual-time-budget=4000", "--window-size=1280,900", f"--screenshot={shot}"
        )
        assert shot.stat().st_size > 10_000
        print(f"screenshot kept at {shot}")
    finally:
        up.stop()
