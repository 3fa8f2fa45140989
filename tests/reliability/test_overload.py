"""Overload: the camera runs at 3x what the detector can do, in live flow.

Memory must stay flat and every dropped frame must be accounted for downstream. Latency is
printed beside its target (2 x inference + 20 ms); it is asserted in bench/, not here.
"""

import json
import os
import time

import psutil

from shared.procs import wait_for

DURATION_S = float(os.environ.get("VISIONMESH_OVERLOAD_S", "60"))
WARMUP_S = 10.0


def rss_mb(proc) -> float:
    return psutil.Process(proc.pid).memory_info().rss / 2**20


def monitor_stats(mesh) -> dict:
    replies = mesh.session.get("vm/monitor/stats", timeout=3)
    return next(json.loads(r.ok.payload.to_string()) for r in replies if r.ok)["cameras"]["cam0"]


def flowing(mesh, min_frames: int):
    """The detector's status once it has detected ``min_frames`` frames and published its inference
    gauge, and tracks of them have reached the monitor: the whole pipeline is running."""
    status = mesh.stats("detector", "det")
    if status.counters.get("frames_detected", 0) < min_frames or "inference_ms_mean" not in status.gauges:
        return None
    replies = mesh.session.get("vm/monitor/stats", timeout=3)
    cameras = next((json.loads(r.ok.payload.to_string()) for r in replies if r.ok), {}).get("cameras", {})
    return status if cameras.get("cam0", {}).get("frames_tracked", 0) > 0 else None


def caught_up(mesh):
    """The monitor's view once every frame the detector detected has been tracked by the tracker and
    seen by the monitor (the camera has stopped, so the detector's count no longer moves). The
    tracker's ``work_done`` is refreshed with its reorder counters, so they are up to date too."""
    detected = mesh.stats("detector", "det").counters.get("frames_detected", 0)
    tracked = mesh.stats("tracker", "trk").counters.get("work_done", 0)
    cam = monitor_stats(mesh)
    return cam if cam["frames_detected"] == detected == tracked else None


def test_overload_live_flow(mesh, shared_data):
    det = mesh.start("detector", "detector", "--instance", "det", "--threads", "1", "--assets", str(shared_data))
    trk = mesh.start("tracker", "tracker", "--instance", "trk")
    mon = mesh.start("monitor", "monitor", "--instance", "mon", "--http", "")
    for service, instance, proc in [("detector", "det", det), ("tracker", "trk", trk), ("monitor", "mon", mon)]:
        mesh.wait_ready(service, instance, proc=proc)
    # The detector's capacity, measured first on a gentle stream.
    probe = mesh.start("probe", "camera", "--source", "synthetic", "--fps", "30")
    status = wait_for(lambda: flowing(mesh, min_frames=60), 60, step=0.2)
    assert status is not None, f"{det.log_tail()}\n{trk.log_tail()}\n{mon.log_tail()}"
    inference_ms = status.gauges["inference_ms_mean"]
    probe.stop()
    capacity = 1000.0 / inference_ms
    fps = min(3 * capacity, 200)
    cam = mesh.start("camera", "camera", "--source", "synthetic", "--fps", f"{fps:.1f}")
    mesh.wait_ready("camera", "cam0", proc=cam)
    time.sleep(WARMUP_S)  # the load itself: memory is measured only after it has run a while
    procs = {"camera": cam, "detector": det, "tracker": trk, "monitor": mon}
    start_rss = {name: rss_mb(p) for name, p in procs.items()}
    time.sleep(DURATION_S)  # the load itself: the overload runs this long
    end_rss = {name: rss_mb(p) for name, p in procs.items()}
    stats = monitor_stats(mesh)
    cam.stop()
    final = wait_for(lambda: caught_up(mesh), 30, step=0.2)
    assert final is not None, (
        f"the last detections never reached the tracker and the monitor: detector "
        f"{mesh.stats('detector', 'det').counters}, tracker {mesh.stats('tracker', 'trk').counters}, "
        f"monitor {monitor_stats(mesh)}"
    )
    det_counters = mesh.stats("detector", "det").counters
    trk_counters = mesh.stats("tracker", "trk").counters
    lat = stats["latency_ms"]["detections"]
    inf = stats["inference_ms"]
    print(
        f"\ndetector capacity {capacity:.1f} fps (inference {inference_ms:.1f} ms, 1 thread); "
        f"camera at {fps:.1f} fps ({fps / capacity:.1f}x) for {DURATION_S:.0f} s"
    )
    print(
        f"published {stats['stages']['frame']['fps']:.1f} fps, detected"
        f" {stats['stages']['detections']['fps']:.1f} fps; e2e capture->detections p50 {lat['p50']:.1f}"
        f" p95 {lat['p95']:.1f} p99 {lat['p99']:.1f} ms; target p99 <= 2 x {inf['mean']:.1f} + 20"
        f" = {2 * inf['mean'] + 20:.1f} ms"
    )
    for name in procs:
        print(f"RSS {name}: {start_rss[name]:.1f} -> {end_rss[name]:.1f} MB ({end_rss[name] - start_rss[name]:+.1f})")
    dropped = det_counters.get("frames_dropped", 0)
    print(
        f"dropped: detector counted {dropped} (ring skipped {det_counters.get('frames_skipped', 0)}); "
        f"tracker saw {trk_counters.get('reorder_gaps', 0)} gaps; monitor saw "
        f"{final['stages']['detections']['seq_gaps']} gaps in detections, "
        f"{final['stages']['frame']['seq_gaps']} in frames"
    )
    for name in procs:
        assert end_rss[name] - start_rss[name] <= 10.0, name
    assert dropped > 0.5 * (fps - capacity) * DURATION_S  # it really was overloaded
    assert dropped == trk_counters.get("reorder_gaps", 0) == final["stages"]["detections"]["seq_gaps"]
    assert trk_counters.get("reorder_late", 0) == 0 and det.alive() and trk.alive() and mon.alive()
