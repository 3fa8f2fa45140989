"""Faults with real processes and real kill -9: the pipeline heals and loses no event."""

import collections
import json
import os
import signal
import time
import urllib.request

import psutil

from shared.procs import wait_for
from tests.harness import free_port
from tests.helpers_up import DEMO_VIDEO as VIDEO
from tests.helpers_up import QUIET, on_assets, start_up


def get_json(url: str):
    with urllib.request.urlopen(url, timeout=2) as r:
        return json.loads(r.read())


def child_by_instance(up_pid: int, instance: str) -> psutil.Process | None:
    for child in psutil.Process(up_pid).children():
        try:
            cmd = child.cmdline()
        except psutil.NoSuchProcess:
            continue
        if "--instance" in cmd and cmd[cmd.index("--instance") + 1] == instance:
            return child
    return None


def service_up(base: str, service: str, instance: str):
    try:
        for s in get_json(base + "/api/stats")["services"]:
            if s["service"] == service and s["instance"] == instance:
                return s
    except (OSError, KeyError, ValueError):
        return None
    return None


def tracked_frames(base: str) -> int:
    try:
        return get_json(base + "/api/stats")["cameras"]["cam0"]["stages"]["tracks"]["frames"]
    except (OSError, KeyError, ValueError):
        return -1


def new_events(base: str) -> int:
    try:
        return get_json(base + "/api/stats")["cameras"]["cam0"]["events"]["new"]
    except (OSError, KeyError, ValueError):
        return 0


def test_kill_each_service_in_turn(shared_data, tmp_path):
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    log = tmp_path / "events.jsonl"
    up = start_up(
        tmp_path,
        *on_assets(shared_data),
        "--fps",
        "20",
        "--camera-args",
        "--start-frame 150",  # someone in view
        "--http",
        f"127.0.0.1:{port}",
        "--events-log",
        str(log),
        *QUIET,
    )
    figures = []
    try:
        assert wait_for(lambda: tracked_frames(base) > 20 and new_events(base) >= 1, 90), up.log()[-3000:]
        for service, instance in [
            ("detector", "detector-0"),
            ("tracker", "tracker"),
            ("camera", "cam0"),
            ("monitor", "monitor"),
        ]:
            victim = child_by_instance(up.pid, instance)
            others = [c for c in psutil.Process(up.pid).children() if c.pid != victim.pid]
            before = tracked_frames(base)
            os.kill(victim.pid, signal.SIGKILL)
            killed = time.monotonic()
            row = {"killed": instance}
            if service != "monitor":
                down = wait_for(lambda: (s := service_up(base, service, instance)) and not s["up"], 3)
                row["monitor_saw_down_s"] = round(time.monotonic() - killed, 3)
                assert down, f"monitor did not show {instance} down"
                assert row["monitor_saw_down_s"] < 1.0, row
            replacement = wait_for(lambda: (c := child_by_instance(up.pid, instance)) and c.pid != victim.pid and c, 15)
            assert replacement, f"{instance} was not restarted"
            restarted = time.monotonic()
            row["restarted_after_s"] = round(restarted - killed, 2)
            assert all(c.is_running() for c in others), "the others keep running"
            if service != "monitor":
                st = wait_for(lambda: (s := service_up(base, service, instance)) and s["up"] and s, 30)
                assert st and st["restarts"] >= 1
                row["monitor_saw_up_s"] = round(time.monotonic() - killed, 2)
            # Frames reach tracks again, measured from the moment the new process is ready.
            ready = wait_for(lambda: (s := service_up(base, service, instance)) and s["up"], 30)
            assert ready
            t_ready = time.monotonic()
            start = tracked_frames(base)
            flowing = wait_for(lambda: tracked_frames(base) > max(start, before) + 3, 10)
            row["tracks_again_after_ready_s"] = round(time.monotonic() - t_ready, 2)
            assert flowing, f"no tracks after restarting {instance}"
            assert row["tracks_again_after_ready_s"] < 3.0, row
            figures.append(row)
    finally:
        up.stop(timeout=8)
    for row in figures:
        print(row)
    # The events log: per tracker run, event ids 0..n with no gap or repeat (backfill after the
    # monitor's restart filled its gap), and one new and at most one end per track; every track
    # of a run that was not killed has exactly one end.
    events = [json.loads(line) for line in log.read_text().splitlines()]
    by_run = collections.defaultdict(list)
    for e in events:
        by_run[e["tracker"]].append(e)
    assert len(by_run) == 2, "the tracker was killed once: two runs"
    for run, evs in by_run.items():
        ids = [e["event_id"] for e in evs]
        assert ids == list(range(len(ids))), f"{run}: ids {ids}"
        kinds = collections.defaultdict(collections.Counter)
        for e in evs:
            kinds[e["track_id"]][e["kind"]] += 1
        for track_id, c in kinds.items():
            assert c["new"] == 1 and c["end"] <= 1, (run, track_id, c)
    final_run = max(by_run, key=lambda r: by_run[r][0]["publish_ns"])
    ends = collections.Counter(e["track_id"] for e in by_run[final_run] if e["kind"] == "end")
    news = collections.Counter(e["track_id"] for e in by_run[final_run] if e["kind"] == "new")
    assert ends == news, "the run stopped cleanly ended every track"
    print(f"events log: {len(events)} events over {len(by_run)} tracker runs, no gap, no repeat")


def links_to(port: int, procs) -> list:
    """The established TCP connections of the living ``procs`` to ``port`` on this host."""
    return [
        c
        for p in procs
        if p.alive()
        for c in psutil.Process(p.pid).net_connections(kind="tcp")
        if c.raddr and c.raddr.port == port and c.status == psutil.CONN_ESTABLISHED
    ]


def test_router_restart_clients_reconnect(tmp_path, shared_data):
    from tests.harness import Mesh

    mesh = Mesh(tmp_path)
    try:
        args = ["-m", "client"]
        mesh.start("camera", "camera", "--source", "synthetic", "--fps", "20", *args)
        mesh.start("detector", "detector", "--instance", "det", "--assets", str(shared_data), *args)
        mesh.start("tracker", "tracker", "--instance", "trk", *args)
        for service, instance in [("camera", "cam0"), ("detector", "det"), ("tracker", "trk")]:
            mesh.wait_ready(service, instance)

        def tracked():
            try:
                return mesh.stats("tracker", "trk").counters.get("frames_tracked", 0)
            except AssertionError:
                return 0

        # Ready is not yet flowing: the first tracks follow the detector's first inference.
        assert wait_for(lambda: tracked() > 0, 30, step=0.2)
        before = tracked()
        mesh.router.kill9()
        # The outage reaches the clients: none of them holds an open link to the router's port.
        assert wait_for(lambda: not links_to(mesh.port, mesh.procs), 10), links_to(mesh.port, mesh.procs)
        mesh.router = mesh.start("router2", "router", "-l", mesh.endpoint, connect=False)
        t0 = time.monotonic()
        resumed = wait_for(lambda: tracked() > before + 10, 30, step=0.3)
        print(f"router restarted: clients reconnected and tracks resumed in {time.monotonic() - t0:.1f} s")
        assert resumed, "\n".join(p.log()[-1500:] for p in mesh.procs)
    finally:
        mesh.close()


def test_corrupt_video_is_a_clear_error(tmp_path, shared_data, mesh):
    data = (shared_data / VIDEO).read_bytes()
    truncated = tmp_path / "truncated.mp4"
    truncated.write_bytes(data[: len(data) // 3])
    cam = mesh.start("camera", "camera", "--source", str(truncated), "--no-loop", "--fps", "500")
    code = cam.wait(60)
    out = cam.log()
    print(f"truncated video: exit {code}; {out.strip().splitlines()[-1]}")
    # Either the file cannot be opened at all (exit 2, one line), or it plays until the damage
    # and the camera stops with the error in its status (exit 1).
    assert code in (1, 2)
    assert "truncated.mp4" in out
    if code == 2:
        assert "Traceback" not in out and "cannot open video" in out
    else:
        assert "source error" in out and "stopped" in out


def test_network_stream_drop_reconnects_with_backoff(mesh):
    from tests.harness import free_port
    from tests.reliability.mjpeg_server import MjpegServer

    port = free_port()
    server = MjpegServer(port)
    server.start()
    try:
        cam = mesh.start("camera", "camera", "--source", f"http://127.0.0.1:{port}/stream.mjpg")
        mesh.wait_ready("camera", "cam0", proc=cam)
        assert wait_for(lambda: mesh.stats("camera", "cam0").counters.get("frames_published", 0) > 10, 20)
        server.stop()
        # The stream is gone: the camera has seen it fail, and fail again after a backoff.
        down = wait_for(lambda: (c := mesh.stats("camera", "cam0").counters).get("source_errors", 0) >= 2 and c, 20)
        assert down, (mesh.stats("camera", "cam0").counters, cam.log_tail())
        server.start()
        before = down.get("frames_published", 0)
        back = wait_for(
            lambda: (
                (c := mesh.stats("camera", "cam0").counters).get("reconnects", 0) >= 1
                and c.get("frames_published", 0) > before + 5
                and c
            ),
            30,
            step=0.3,
        )
        print(
            f"stream dropped: source errors {down.get('source_errors', 0)}, then "
            f"reconnects {back and back.get('reconnects')}, frames {before} -> {back and back.get('frames_published')}"
        )
        assert back, cam.log()[-2000:]
        assert back["source_errors"] >= 1 and cam.alive()
    finally:
        server.stop()
