"""`visionmesh list/echo/hz/stats/health` and the standalone examples against a running pipeline."""

import ast
import json
import subprocess
import sys
import time

import pytest
import yaml

from shared import messages as m
from shared.procs import wait_for
from tests.harness import REPO, visionmesh
from tests.samples import detections, person

VIDEO = "videos/one-by-one-person-detection.mp4"


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory, shared_data):
    from tests.harness import Mesh

    mesh = Mesh(tmp_path_factory.mktemp("pipeline"))
    try:
        # From frame 150 a person is in view at once, so events come early.
        mesh.start("camera", "camera", "--source", str(shared_data / VIDEO), "--fps", "15", "--start-frame", "150")
        mesh.start("detector", "detector", "--instance", "detector-0", "--assets", str(shared_data))
        mesh.start("tracker", "tracker")
        mesh.start("monitor", "monitor", "--http", "")
        for service, instance in [("camera", "cam0"), ("detector", "detector-0"), ("tracker", "*"), ("monitor", "*")]:
            mesh.wait_ready(service, instance)
        wait_for(lambda: mesh.stats("tracker", "*").counters.get("events_new", 0) >= 1, 60, 0.5, what="a first event")
        yield mesh
    finally:
        mesh.close()


def tool(mesh, *args, timeout=30):
    out = subprocess.run(
        visionmesh(*args, "-e", mesh.endpoint, "--no-multicast-scouting"),
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=REPO,
    )
    return out


def example(mesh, name, *args, timeout=30):
    argv = [sys.executable, str(REPO / "examples" / name), "-e", mesh.endpoint, "--no-multicast-scouting", *args]
    return subprocess.run(argv, capture_output=True, text=True, timeout=timeout, cwd=REPO / "examples")


def first_lines(mesh, name, n, timeout=30):
    """Run an example that follows a stream forever; keep its first ``n`` lines, then stop it."""
    argv = [sys.executable, str(REPO / "examples" / name), "-e", mesh.endpoint, "--no-multicast-scouting"]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, text=True, cwd=REPO / "examples")
    lines = []
    try:
        deadline = time.monotonic() + timeout
        while len(lines) < n and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if line:
                lines.append(line.strip())
    finally:
        proc.kill()
        proc.wait(5)
    return lines


def test_list_shows_services_and_keys(pipeline):
    out = tool(pipeline, "list", "--duration", "1.5")
    assert out.returncode == 0, out.stderr
    print(out.stdout)
    for name in ("camera", "detector", "tracker", "monitor", "router"):
        assert name in out.stdout
    assert "vm/cam0/frame" in out.stdout and "vm/cam0/tracks" in out.stdout


def test_echo_json_and_yaml(pipeline):
    out = tool(pipeline, "echo", "cam0/detections", "--once")
    msg = json.loads(out.stdout)
    assert msg["type"] == "Detections" and msg["camera_id"] == "cam0" and "detections" in msg
    out = tool(pipeline, "echo", "cam0/frame", "--once", "--format", "yaml")
    frame = yaml.safe_load(out.stdout.split("---")[0])
    assert frame["type"] == "Frame" and frame["data"] == f"<{768 * 432 * 3} bytes>"
    raw = json.loads(tool(pipeline, "echo", "cam0/tracks", "--once", "--raw").stdout)
    assert raw["encoding"] == "application/msgpack;visionmesh.Tracks/1" and "tracks" in raw["payload"]


def test_hz_measures_rate_and_latency(pipeline):
    out = tool(pipeline, "hz", "cam0/frame", "--duration", "3.5")
    print(out.stdout)
    lines = [line for line in out.stdout.splitlines() if line.startswith("rate")]
    assert lines, out.stdout + out.stderr
    rate = float(lines[-1].split()[1])
    assert 10 < rate < 20  # the camera publishes at 15 fps
    assert "jitter" in lines[-1] and "bw" in lines[-1] and "latency p50" in lines[-1]


def test_stats_and_health(pipeline):
    out = tool(pipeline, "stats")
    assert out.returncode == 0 and "camera cam0" in out.stdout and "detections" in out.stdout, out.stderr
    assert json.loads(tool(pipeline, "stats", "--json").stdout)["cameras"]["cam0"]["stages"]["tracks"]["frames"] > 0
    assert tool(pipeline, "health", "detector").returncode == 0
    assert tool(pipeline, "health", "camera", "cam0").returncode == 0
    missing = tool(pipeline, "health", "camera", "nosuchcam", "--timeout", "1")
    assert missing.returncode == 1 and "down" in missing.stdout


def test_examples_print_count_backfill_and_save(pipeline, tmp_path):
    lines = first_lines(pipeline, "print_detections.py", 3)
    assert len(lines) == 3 and all(line.startswith("cam0 #") for line in lines), lines
    counts = first_lines(pipeline, "count_unique.py", 1)
    assert counts and ast.literal_eval(counts[0]).get("cam0/person", 0) >= 1, counts  # from the history alone
    history = example(pipeline, "backfill_events.py", "--no-follow")
    assert history.returncode == 0, history.stderr
    kinds = [line.split()[1] for line in history.stdout.splitlines()]
    assert "new" in kinds, history.stdout
    ids = [int(line.split()[0]) for line in history.stdout.splitlines()]
    assert ids == sorted(set(ids)), "no repeats, in order"
    saved = example(pipeline, "save_annotated.py", "--out", str(tmp_path / "ann"), "--count", "2")
    assert saved.returncode == 0, saved.stderr
    images = sorted((tmp_path / "ann").glob("cam0_*.ppm"))
    assert len(images) == 2 and images[0].read_bytes().startswith(b"P6 768 432 255\n")


def test_events_carry_thumbnails_and_unique_counts_reset(pipeline):
    import msgspec
    import zenoh

    replies = [
        r.ok
        for r in pipeline.session.get("vm/cam0/events/history", timeout=3, consolidation=zenoh.ConsolidationMode.NONE)
        if r.ok
    ]
    events = [msgspec.msgpack.decode(r.payload.to_bytes()) for r in replies]
    assert events and all(e["thumbnail_jpeg"][:2] == b"\xff\xd8" for e in events)
    # A camera of the test's own: three people, far apart, for 8 frames; then, after the reset,
    # only the first of them for 8 more. Counting starts again at the reset: only the people
    # seen after it count, so 3 before and 1 after.
    people = [person([40 + 220 * i, 60, 120 + 220 * i, 300], 0.9) for i in range(3)]
    before = feed_unique(pipeline, "cam9", [people] * 8, first_seq=0)
    list(pipeline.session.get("vm/svc/tracker/*/stats?reset", timeout=3))
    after = feed_unique(pipeline, "cam9", [people[:1]] * 8, first_seq=8)
    print(f"unique persons of 3 before the reset {before}, of 1 after it {after}; {len(events)} events")
    assert (before, after) == (3, 1)


def feed_unique(mesh, camera_id: str, frames: list, first_seq: int) -> int:
    """The tracker's unique person count of ``camera_id`` once it has tracked ``frames`` (each a
    list of Detection) sent as Detections from ``first_seq`` on, 15 frames a second apart. The
    count is refreshed with ``tracked.<camera>``, so it is up to date then."""
    start_ns = time.time_ns()
    for i, objects in enumerate(frames):
        seq = first_seq + i
        msg = detections(objects, camera_id=camera_id, seq=seq, stamp_ns=start_ns + i * 66_666_667)
        mesh.session.put(f"vm/{camera_id}/detections", m.encode(msg), encoding=m.Detections.wire_encoding())
    tracked = first_seq + len(frames)
    counters = wait_for(
        lambda: (c := mesh.stats("tracker", "*").counters).get(f"tracked.{camera_id}", 0) >= tracked and c,
        10,
        what=f"the tracker to track {tracked} frames of {camera_id}",
    )
    return counters.get(f"unique.{camera_id}.person", 0)


def test_list_types_and_echo_waits_saying_so(pipeline):
    out = tool(pipeline, "list", "-t", "--duration", "1.5")
    assert out.returncode == 0, out.stderr
    rows = {line.split()[0]: line.split()[-1] for line in out.stdout.splitlines() if line.startswith("vm/cam0/")}
    assert rows["vm/cam0/frame"] == "Frame" and rows["vm/cam0/tracks"] == "Tracks", out.stdout
    argv = visionmesh("echo", "cam0/nobody", "-e", pipeline.endpoint, "--no-multicast-scouting")
    proc = subprocess.Popen(argv, stderr=subprocess.PIPE, text=True, cwd=REPO)
    try:
        line = proc.stderr.readline()  # after about 2 s; echo keeps waiting
        assert line.strip() == "no publisher yet on vm/cam0/nobody (still waiting)"
        assert proc.poll() is None
    finally:
        proc.kill()
        proc.wait(5)


def test_tools_say_where_they_looked_when_nothing_answers():
    from services.tools.discover import LOCAL_ENDPOINT, with_default_endpoint
    from shared.procs import free_port
    from shared.settings import CommonSettings

    assert with_default_endpoint(CommonSettings()).connect == [LOCAL_ENDPOINT]
    assert with_default_endpoint(CommonSettings(connect=["tcp/h:1"])).connect == ["tcp/h:1"]
    nowhere = f"tcp/127.0.0.1:{free_port()}"
    for args in (["list"], ["stats"], ["echo", "cam0/frame"]):
        out = subprocess.run(visionmesh(*args, "-e", nowhere), capture_output=True, text=True, timeout=30)
        assert out.returncode == 1 and f"no pipeline found: nothing listens on {nowhere}" in out.stderr
    out = subprocess.run(visionmesh("health", "detector", "-e", nowhere), capture_output=True, text=True, timeout=30)
    assert out.returncode == 1 and out.stdout.startswith("detector not found: no pipeline found")


def test_info_names_publishers_and_subscribers(pipeline):
    argv = [sys.executable, "-m", "services.tools.info", "cam0/detections", "-e", pipeline.endpoint]
    out = subprocess.run(argv, capture_output=True, text=True, timeout=30, cwd=REPO)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert "Type: Detections" in lines and "Publisher count: 1" in lines, out.stdout
    assert "  detector/detector-0" in lines
    subscribers = lines[lines.index(next(line for line in lines if line.startswith("Subscriber count"))) + 1 :]
    assert {"  tracker/" in "\n".join(subscribers), "  monitor/" in "\n".join(subscribers)} == {True}
    assert "Subscribers matched by Zenoh: yes" in lines
