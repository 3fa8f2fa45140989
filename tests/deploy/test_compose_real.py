"""docker-compose.yml on the real Docker engine: the project's Dockerfile and compose file, plus
tests/deploy/compose.offline.yml (no image registry is reachable here: a stand-in base image and
``visionmesh router`` for the official eclipse/zenoh router; see that file and docs/deploy.md).

One live deployment is brought up once for the module and looked at from the host the way a user
would: healthchecks, host tools through the published router port, the web page, the containers'
user, shared memory between containers, a crashed detector coming back, a second replica, and
``down -v``. A lossless run of the demo video is a project of its own. Every project has a name
of its own and free host ports, and is always taken down.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import threading
import time
import urllib.request
from pathlib import Path

import cv2
import pytest
import zenoh

from shared import messages as m
from shared.procs import wait_for
from tests.deploy import docker_base
from tests.deploy.compose_project import (
    ComposeProject,
    require_engine,
    tx_bytes,
    zenoh_segments,
)
from tests.harness import client_config, free_port, visionmesh

pytestmark = pytest.mark.timeout(900)

VIDEO = "videos/one-by-one-person-detection.mp4"
PIPELINE = ["zenoh", "camera", "detector", "tracker", "monitor"]
HEALTHY_WITHIN_S = 150  # healthchecks every 10 s, 30 s start period, model load on 2 busy cores
SERVICE_UID = 10001
PERSONS_IN_DEMO = 6  # six people walk in one at a time (shared/data SOURCES.md; test_pipeline.py)


@pytest.fixture(scope="module")
def offline_images():
    """The stand-in base (cached by its recipe's hash) and the project's image built on it."""
    tool = require_engine()
    if os.geteuid() != 0:
        pytest.skip("building the stand-in base image needs root (debootstrap, chroot)")
    started = time.monotonic()
    base = docker_base.ensure()
    base_s = time.monotonic() - started
    builder = ComposeProject(tool, f"vmbuild{os.getpid()}", {"BASE_IMAGE": base})
    builder.run("build", "zenoh", timeout=900)
    print(
        f"base image {base} ready in {base_s:.0f} s; project image built in {time.monotonic() - started - base_s:.0f} s"
    )
    return tool, base


def new_project(offline_images, shared_data: Path, suffix: str, extra_files=(), **env) -> ComposeProject:
    tool, base = offline_images
    ports = {"ZENOH_PORT": str(free_port()), "HTTP_PORT": str(free_port())}
    return ComposeProject(
        tool,
        f"vmtest{os.getpid()}{suffix}",
        {"BASE_IMAGE": base, "ASSETS_DIR": str(shared_data), **ports, **env},
        extra_files,
    )


def router(project: ComposeProject) -> str:
    return f"tcp/127.0.0.1:{project.env['ZENOH_PORT']}"


def http_get(project: ComposeProject, path: str) -> bytes:
    with urllib.request.urlopen(f"http://127.0.0.1:{project.env['HTTP_PORT']}{path}", timeout=5) as reply:
        return reply.read()


def host_tool(project: ComposeProject, *args: str) -> str:
    argv = visionmesh(*args, "-e", router(project), "-m", "client", "--no-multicast-scouting")
    done = subprocess.run(argv, check=False, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, f"{' '.join(args)}: exit {done.returncode}\n{done.stdout}{done.stderr}"
    return done.stdout


class Watch:
    """A Zenoh client session on the published router port, recording detections and tracks."""

    def __init__(self, project: ComposeProject):
        self.session = zenoh.open(client_config(router(project), "client"))
        self.lock = threading.Lock()
        self.detections: list[tuple[float, int, str]] = []
        self.tracks: list[float] = []
        self.subs = [
            self.session.declare_subscriber("vm/cam0/detections", self._on_detections),
            self.session.declare_subscriber("vm/cam0/tracks", self._on_tracks),
        ]

    def _on_detections(self, sample):
        msg = m.decode(sample.payload.to_bytes(), m.Detections, str(sample.encoding))
        with self.lock:
            self.detections.append((time.monotonic(), msg.seq, msg.instance))

    def _on_tracks(self, sample):
        with self.lock:
            self.tracks.append(time.monotonic())

    def wait(self, condition, timeout: float, what: str) -> None:
        def holds() -> bool:
            with self.lock:
                return condition(self)

        if not wait_for(holds, timeout, step=0.2):
            raise AssertionError(f"{what} within {timeout} s")

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()
        self.session.close()


@pytest.fixture(scope="module")
def live(offline_images, shared_data):
    project = new_project(offline_images, shared_data, "live")
    try:
        project.run("up", "-d", "--no-build", timeout=300)
        yield project
    finally:
        project.down()


def test_every_service_becomes_healthy_by_its_own_healthcheck(live):
    took = live.wait_healthy(PIPELINE, HEALTHY_WITHIN_S)
    print(f"healthy after (s): {took}")


def test_host_tools_see_tracks_through_the_published_router_port(live):
    live.wait_healthy(PIPELINE, HEALTHY_WITHIN_S)
    listing = host_tool(live, "list", "--duration", "3")
    print(listing)
    rates = {
        line.split()[0]: float(line.split()[1])
        for line in listing.splitlines()
        if line.startswith("vm/") and len(line.split()) == 2
    }
    assert rates.get("vm/cam0/tracks", 0) > 0, f"no tracks seen by `visionmesh list`:\n{listing}"
    for service in ("camera", "detector", "tracker", "monitor", "router"):
        assert any(line.startswith(service) for line in listing.splitlines()), f"{service} not listed"
    stats = json.loads(host_tool(live, "stats", "--json"))
    assert stats["cameras"]["cam0"]["stages"]["tracks"]["frames"] > 0, stats["cameras"]["cam0"]


def test_live_page_and_api_stats_on_the_published_port(live):
    live.wait_healthy(PIPELINE, HEALTHY_WITHIN_S)
    stages = json.loads(http_get(live, "/api/stats"))["cameras"]["cam0"]["stages"]
    print("api/stats stages:", stages)
    assert stages["frame"]["fps"] > 0 and stages["tracks"]["fps"] > 0
    assert b"<html" in http_get(live, "/").lower()


def test_containers_run_as_uid_10001(live):
    live.wait_healthy(PIPELINE, HEALTHY_WITHIN_S)
    for service in PIPELINE:
        for container in live.containers(service):
            status = Path(f"/proc/{live.service_pid(container)}/status").read_text()
            uids = next(line.split()[1:] for line in status.splitlines() if line.startswith("Uid:"))
            assert uids == [str(SERVICE_UID)] * 4, f"{service}: uids {uids}"


def test_frames_cross_containers_through_zenoh_shared_memory(live, shared_data):
    """The detector maps the camera's SHM pool, a file in the host's /dev/shm owned by the
    services' uid, and the camera sends a small fraction of its frames' bytes on the network."""
    live.wait_healthy(PIPELINE, HEALTHY_WITHIN_S)
    camera_pid = live.service_pid(live.containers("camera")[0])
    pool_bytes = _camera_pool_bytes(live)
    watch = Watch(live)
    try:
        watch.wait(lambda w: len(w.detections) >= 5, 30, "no detections")
        sent_before = tx_bytes(camera_pid)
        published_before, since = _frames_published(watch), time.monotonic()
        enough = wait_for(lambda: _frames_published(watch) - published_before >= 30, 30, step=0.2)
        assert enough, "the camera published fewer than 30 frames in 30 s"
        sent = tx_bytes(camera_pid) - sent_before
        frames, took = _frames_published(watch) - published_before, time.monotonic() - since
    finally:
        watch.close()
    pools = {seg: size for seg, size in zenoh_segments(camera_pid).items() if size == pool_bytes}
    assert pools, f"the camera maps no {pool_bytes}-byte pool: {zenoh_segments(camera_pid)}"
    mapped_by = [
        service
        for service in ("detector", "tracker", "monitor")
        if set(pools) & set(zenoh_segments(live.service_pid(live.containers(service)[0])))
    ]
    assert "detector" in mapped_by, f"the detector maps none of the camera's pools {sorted(pools)}"
    for segment in pools:
        assert os.stat(segment).st_uid == SERVICE_UID
    video = cv2.VideoCapture(str(shared_data / VIDEO))  # the demo video the camera plays (bgr8)
    frame_bytes = int(video.get(cv2.CAP_PROP_FRAME_WIDTH)) * int(video.get(cv2.CAP_PROP_FRAME_HEIGHT)) * 3
    video.release()
    print(
        f"camera: {frames} frames published in {took:.1f} s, {sent} bytes sent on the network"
        f" ({frames * frame_bytes} bytes of pixels); pool {sorted(pools)} mapped by {mapped_by}"
    )
    assert frames >= 20
    assert sent < frames * frame_bytes / 20, "the frames went over the network, not shared memory"


def _camera_pool_bytes(project: ComposeProject) -> int:
    """The camera's pool size, from the Zenoh setting compose gives it."""
    env = project.inspect(project.containers("camera")[0])["Config"]["Env"]
    key = "transport/shared_memory/transport_optimization/pool_size:"
    cfg = next(v.partition("=")[2] for v in env if v.startswith("VISIONMESH_CFG="))
    return int(cfg.split(key, 1)[1].split(",")[0])


def _frames_published(watch: Watch) -> int:
    for reply in watch.session.get("vm/svc/camera/cam0/stats", timeout=3.0):
        if reply.ok:
            return m.decode(reply.ok.payload.to_bytes(), m.Status, str(reply.ok.encoding)).counters["frames_published"]
    raise AssertionError("the camera answered no stats query")


def test_a_crashed_detector_is_restarted_by_the_restart_policy(live):
    """SIGKILL of the detector's process (a crash): the container exits, restart: unless-stopped
    starts it again, and tracks resume. (``docker kill`` is a manual stop for the engine, which
    then skips the restart policy, as for ``docker stop``.)"""
    live.wait_healthy(PIPELINE, HEALTHY_WITHIN_S)
    container = live.containers("detector")[0]
    restarts = live.inspect(container)["RestartCount"]
    watch = Watch(live)
    try:
        os.kill(live.service_pid(container), signal.SIGKILL)
        killed_at = time.monotonic()
        deadline = killed_at + 60
        while live.inspect(container)["RestartCount"] == restarts:
            assert time.monotonic() < deadline, f"not restarted\n{live.logs('detector')}"
            time.sleep(0.5)
        took = live.wait_healthy(["detector"], HEALTHY_WITHIN_S)
        watch.wait(
            lambda w: (
                sum(t > killed_at + 1 for t, _, _ in w.detections) >= 10
                and sum(t > killed_at + 1 for t in w.tracks) >= 10
            ),
            60,
            "no tracks after the restart",
        )
    finally:
        watch.close()
    print(
        f"detector restarted (RestartCount {restarts} -> {live.inspect(container)['RestartCount']}),"
        f" healthy again after {took['detector']} s, tracks resumed"
    )


def test_two_detector_replicas_share_the_frames(live):
    live.wait_healthy(PIPELINE, HEALTHY_WITHIN_S)
    live.run("up", "-d", "--no-build", "--no-recreate", "--scale", "detector=2", timeout=300)
    live.wait_healthy(["detector"], HEALTHY_WITHIN_S, replicas={"detector": 2})
    watch = Watch(live)
    try:
        settle = time.monotonic() + 5  # both replicas learn of each other from their heartbeats

        def both_share(w: Watch) -> bool:
            recent = [(seq, inst) for t, seq, inst in w.detections if t > settle]
            return len({inst for _, inst in recent}) == 2 and len(recent) >= 30

        watch.wait(both_share, 60, "two replicas did not both detect")
        with watch.lock:
            recent = [(seq, inst) for t, seq, inst in watch.detections if t > settle]
    finally:
        watch.close()
    per_replica = {inst: sum(1 for _, i in recent if i == inst) for inst in {i for _, i in recent}}
    print(f"detections per replica: {per_replica}")
    assert len({seq for seq, _ in recent}) == len(recent), "a frame was detected by both replicas"
    assert min(per_replica.values()) >= len(recent) / 4, per_replica


def test_down_removes_every_container_network_and_volume(live):
    assert any(live.leftovers().values()), "nothing to take down"
    live.down()
    left = live.leftovers()
    assert not any(left.values()), f"left behind: {left}"


def test_lossless_demo_video_every_frame_and_six_people(offline_images, shared_data, tmp_path):
    """FLOW=lossless LOOP=false: the monitor's summary counts every frame of the video once."""
    video = cv2.VideoCapture(str(shared_data / VIDEO))
    frames = 0
    while video.grab():
        frames += 1
    video.release()
    once = tmp_path / "camera-once.yml"  # the camera exits 0 at the end; it must not play again
    once.write_text('services:\n  camera:\n    restart: "no"\n')
    project = new_project(
        offline_images, shared_data, "lossless", (once,), FLOW="lossless", LOOP="false", SOURCE=f"/assets/{VIDEO}"
    )
    try:
        project.run("up", "-d", "--no-build", *PIPELINE[:1], *PIPELINE[2:], timeout=300)
        project.wait_healthy(["zenoh", "detector", "tracker", "monitor"], HEALTHY_WITHIN_S)
        started = time.monotonic()
        project.run("up", "-d", "--no-build", "camera", timeout=120)
        camera = project.containers("camera")[0]

        def summary() -> str | None:
            log = project.logs("monitor", tail=20)
            if "summary cam0:" in log:
                return log
            state = project.inspect(camera)["State"]
            assert not (state["Status"] == "exited" and state["ExitCode"] != 0), (
                f"the camera gave up (exit {state['ExitCode']})\n{project.logs()}"
            )
            return None

        log = wait_for(summary, 420, step=0.5)
        assert log, f"no summary in 420 s\n{project.logs()}"
        cam = json.loads(http_get(project, "/api/stats"))["cameras"]["cam0"]
        print(
            f"lossless run in {time.monotonic() - started:.0f} s:",
            next(line for line in log.splitlines() if "summary cam0:" in line),
        )
        assert (cam["frames_in"], cam["frames_detected"], cam["frames_tracked"]) == (frames,) * 3
        assert cam["lost"] == {"frame": 0, "detections": 0, "tracks": 0}
        assert cam["unique"] == {"person": PERSONS_IN_DEMO}
        assert f"summary cam0: frames in {frames}, detected {frames}, tracked {frames}" in log
    finally:
        project.down()
    assert not any(project.leftovers().values())
