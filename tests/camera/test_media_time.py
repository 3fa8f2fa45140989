"""#27: media time from the source when it has one, one host clock for the rest.

In process: which time each kind of source gives (services/sources/media_time.py), the shared
monotonic-to-realtime mapping (shared/clock.py), TUM timestamps read exactly. Real processes:
two TUM folders whose timestamps are years from the wall clock, cameras started at different
moments, stamp every frame with the folders' own times; two live synthetic cameras on one host
share one mapping and each reports its skew."""

from __future__ import annotations

import collections
import math
from decimal import Decimal
from pathlib import Path

import cv2
import numpy as np
import pytest

from services.sources.media_time import RUN_CLOCK, VIDEO_CLOCK, MediaTime
from services.sources.rgbd import stamp_of
from services.sources.source import SourceInfo, open_source
from shared import messages as m
from shared.clock import HOST_CLOCK, MAX_DRIFT_NS, HostClock, host_clock
from shared.procs import wait_for

T0 = "1305031102.175304"  # fr1/desk's first stamp: 2011, far from any wall clock now
FRAMES = 8


class FakeTime:
    def __init__(self, wall: int, mono: int):
        self.wall_ns, self.mono_ns = wall, mono

    def wall(self) -> int:
        return self.wall_ns

    def mono(self) -> int:
        return self.mono_ns


def clock(tmp_path: Path, t: FakeTime) -> HostClock:
    return HostClock(tmp_path / "clock.json", wall=t.wall, monotonic=t.mono)


def test_cameras_of_one_host_share_one_mapping(tmp_path):
    t = FakeTime(wall=1_700_000_000_000_000_000, mono=5_000_000_000)
    first = clock(tmp_path, t)
    t.mono_ns += 3_000_000_000
    t.wall_ns += 3_000_000_000 + 40_000_000  # NTP slewed the wall clock 40 ms meanwhile
    second = clock(tmp_path, t)  # a camera started 3 s later
    assert second.offset_ns == first.offset_ns
    assert second.now_ns() == first.now_ns() == 1_700_000_003_000_000_000  # one instant, one stamp
    assert second.drift_ns() == 40_000_000
    t.wall_ns += MAX_DRIFT_NS + 1  # a step of the wall clock: the next camera renews the mapping
    third = clock(tmp_path, t)
    assert third.offset_ns == first.offset_ns + 40_000_000 + MAX_DRIFT_NS + 1 and third.renewals == 1
    t.mono_ns += 6_000_000_000
    t.wall_ns += 6_000_000_000
    first.now_ns()  # past REFRESH_S: the others read the renewed mapping
    assert first.offset_ns == third.offset_ns


def test_a_mapping_file_that_is_garbage_is_replaced(tmp_path):
    (tmp_path / "clock.json").write_text("{not json")
    t = FakeTime(wall=10**18, mono=10**9)
    assert clock(tmp_path, t).offset_ns == 10**18 - 10**9


class Stub:
    def __init__(self, kind: str, count: int | None, **own):
        self.info = SourceInfo(kind, 10.0, count)
        self.__dict__.update(own)


@pytest.mark.parametrize(
    ("source", "stamp", "clock_name"),
    [
        (
            Stub("folder", 5, stamp_ns=1_305_031_102_175_304_000, clock="source: tum timestamps"),
            1_305_031_102_175_304_000,
            "source: tum timestamps",
        ),
        (
            Stub("ros2", None, stamp_ns=1_600_000_000_000_000_000, clock="source: ros2 header stamps"),
            1_600_000_000_000_000_000,
            "source: ros2 header stamps",
        ),
        (Stub("ros2", None, stamp_ns=None), 2_000_000_000_000_000_000 + 7_000_000, HOST_CLOCK),  # unstamped
        (Stub("file", 100, offset_ns=250_000_000), 1_000_000_000_000_000_000 + 250_000_000, VIDEO_CLOCK),
        (Stub("folder", 100), 1_000_000_000_000_000_000 + 300_000_000, RUN_CLOCK),  # index 3 at 10 fps
        (Stub("synthetic", None), 1_000_000_000_000_000_000 + 300_000_000, RUN_CLOCK),
        (Stub("webcam", None), 2_000_000_000_000_000_000 + 7_000_000, HOST_CLOCK),
    ],
    ids=lambda v: getattr(getattr(v, "info", None), "kind", None) or str(v)[:12],
)
def test_which_time_each_source_gives(tmp_path, source, stamp, clock_name):
    t = FakeTime(wall=2_000_000_000_000_000_000, mono=1_000_000_000)
    host = clock(tmp_path, t)
    got = MediaTime(source, host).stamp(3, 1_007_000_000, run_start_ns=1_000_000_000_000_000_000)
    assert (got.stamp_ns, got.clock) == (stamp, clock_name)
    assert got.skew_ms == pytest.approx((stamp - (2_000_000_000_000_000_000 + 7_000_000)) / 1e6)


def test_tum_timestamps_are_exact():
    assert stamp_of("1305031102.175304") == 1_305_031_102_175_304_000  # float: ...175303936
    assert stamp_of("1305031102.1") == 1_305_031_102_100_000_000
    for bad in ("nan", "inf", "-1", "x", ""):
        with pytest.raises(ValueError):
            stamp_of(bad)


def exact_ns(seconds: str) -> int:
    return int(Decimal(seconds) * 10**9)


def tum_folder(root: Path, stamps: list[str], listed: bool) -> Path:
    """A TUM folder: images named by their stamps, or (``listed``) named frame_N and listed
    with their stamps in rgb.txt, as TUM's own sequences are."""
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    lines = ["# timestamp filename"]
    for i, stamp in enumerate(stamps):
        img = np.full((48, 64, 3), (20 * i) % 256, np.uint8)
        name = f"frame_{i:03d}.png" if listed else f"{stamp}.png"
        cv2.imwrite(str(root / "rgb" / name), img)
        lines.append(f"{stamp} rgb/{name}")
    if listed:
        (root / "rgb.txt").write_text("\n".join(lines) + "\n")
    return root


def stamps_from(t0: str, n: int, period: str = "0.033333") -> list[str]:
    return [str(Decimal(t0) + i * Decimal(period)) for i in range(n)]


def test_a_tum_folder_source_gives_its_own_stamps(tmp_path):
    stamps = stamps_from(T0, 4)
    for listed in (False, True):
        src = open_source(str(tum_folder(tmp_path / f"seq{listed}", stamps, listed)))
        got = []
        for _ in stamps:
            src.read()
            got.append(src.stamp_ns)
        assert got == [exact_ns(s) for s in stamps] and src.clock == "source: tum timestamps"


def test_a_video_file_gives_its_stream_timestamps(shared_data):
    src = open_source(str(shared_data / "videos" / "one-by-one-person-detection.mp4"))
    offsets = []
    for _ in range(3):
        src.read()
        offsets.append(src.offset_ns)
    fps = src.info.fps
    assert offsets == [round(i * 1e9 / fps) for i in range(3)]  # the file's own 10 fps
    src.close()


class Watch:
    """Frames and Status of some cameras, as a plain subscriber sees them."""

    def __init__(self, session, cameras):
        self.frames: dict[str, list[m.Frame]] = collections.defaultdict(list)
        self.status: dict[str, m.Status] = {}
        self.subs = [session.declare_subscriber(f"vm/{c}/frame", self._frame) for c in cameras]
        self.subs.append(session.declare_subscriber("vm/svc/camera/*/status", self._status))

    def _frame(self, sample):
        frame = m.decode(sample.payload.to_bytes(), m.Frame)
        self.frames[frame.camera_id].append(frame)

    def _status(self, sample):
        status = m.decode(sample.payload.to_bytes(), m.Status)
        self.status[status.instance] = status

    def close(self):
        for sub in self.subs:
            sub.undeclare()


def test_two_tum_cameras_started_apart_stamp_with_the_folders_times(mesh, tmp_path):
    stamps = stamps_from(T0, FRAMES, "0.1")  # recorded together: the same times in both
    folders = {"camA": tum_folder(tmp_path / "A", stamps, False), "camB": tum_folder(tmp_path / "B", stamps, True)}
    env = {"VISIONMESH_CLOCK_FILE": str(tmp_path / "clock.json")}
    watch = Watch(mesh.session, folders)
    procs = {}
    try:
        for cam, folder in folders.items():
            procs[cam] = mesh.start(
                cam, "camera", "--camera-id", cam, "--source", str(folder), "--fps", "5", "--no-loop", env=env
            )
            # camB starts only once camA is well into its folder: seconds apart
            wait_for(lambda cam=cam: len(watch.frames[cam]) >= 3, 60, procs=[procs[cam]], what=f"{cam}'s frames")
        for proc in procs.values():
            assert proc.wait(60) == 0, proc.log()[-3000:]
    finally:
        watch.close()
    expected = [exact_ns(s) for s in stamps]
    first_read = {}
    for cam in folders:
        frames = watch.frames[cam]
        assert frames and all(f.stamp_ns == expected[f.seq] for f in frames), [(f.seq, f.stamp_ns) for f in frames]
        first_read[cam] = frames[0].read_ns
        status = watch.status[cam]
        assert status.info["clock"] == "source: tum timestamps"
        # Media time minus the host clock: the folder is from 2011, some 15 years behind.
        assert status.gauges["clock_skew_ms"] < -10 * 365 * 86_400_000
    assert abs(first_read["camB"] - first_read["camA"]) > 0.4e9  # they did start apart


def test_two_live_synthetic_cameras_report_their_skew_on_one_mapping(mesh, tmp_path):
    env = {"VISIONMESH_CLOCK_FILE": str(tmp_path / "clock.json")}
    watch = Watch(mesh.session, ["camA", "camB"])
    try:
        for cam, source in (("camA", "synthetic:160x120"), ("camB", "synthetic-rgbd:160x120")):
            proc = mesh.start(cam, "camera", "--camera-id", cam, "--source", source, "--fps", "10", env=env)
            mesh.wait_ready("camera", cam, proc=proc)

        def both_stamping():
            st = watch.status
            return all(c in st and "clock_skew_ms" in st[c].gauges for c in ("camA", "camB")) and st

        status = wait_for(both_stamping, 60, procs=mesh.procs, what="both cameras' clock skew")
    finally:
        watch.close()
    a, b = status["camA"], status["camB"]
    assert a.info["clock"] == RUN_CLOCK and b.info["clock"] == HOST_CLOCK
    assert a.info["clock_mapping"] == b.info["clock_mapping"]  # one mapping for the host
    assert all(math.isfinite(s.gauges["clock_skew_ms"]) for s in (a, b))
    assert b.gauges["clock_skew_ms"] <= 0  # stamped by the host clock as it renders, before the read ends


def test_a_video_run_from_a_start_frame_starts_at_its_run_start(tmp_path):
    """--start-frame 15 of a 10 fps video: the first frame is at the run's start, as index / fps
    gave it, not 1.5 s after it (a restarted live camera would stamp below its last run)."""
    import cv2

    from services.sources.source import open_source

    video = tmp_path / "v.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter.fourcc(*"MJPG"), 10, (64, 48))
    for i in range(30):
        writer.write(np.full((48, 64, 3), i * 8, np.uint8))
    writer.release()
    source = open_source(str(video))
    source.seek(15)
    source.read()
    got = MediaTime(source, host_clock(), start_frame=15).stamp(0, 0, run_start_ns=1_000_000_000_000_000_000)
    assert got.stamp_ns == 1_000_000_000_000_000_000


def test_a_live_camera_playing_a_video_faster_stamps_at_its_own_pace(tmp_path):
    """--fps 20 of a 10 fps video in live flow: frame 10 is 0.5 s after the run's start (the
    host's clock), not 1 s (the file's), or the stamps would run ahead of the host by 0.5 s a
    second and a restarted camera would stamp below its last run."""
    import cv2

    from services.sources.source import open_source

    video = tmp_path / "v.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter.fourcc(*"MJPG"), 10, (64, 48))
    for i in range(30):
        writer.write(np.full((48, 64, 3), i * 8, np.uint8))
    writer.release()
    source = open_source(str(video))
    for _ in range(11):
        source.read()
    got = MediaTime(source, host_clock(), paced_fps=20).stamp(10, 0, run_start_ns=1_000_000_000_000_000_000)
    assert got.stamp_ns == 1_000_000_000_500_000_000
