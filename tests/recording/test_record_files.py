"""What ``visionmesh record`` leaves on disk: after kill -9, a file the mcap reader reads up to its
last complete chunk; with splitting, valid files in order; after Ctrl-C, a finished file."""

from __future__ import annotations

import signal
import threading
import time

import numpy as np
import pytest
import zenoh
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap.stream_reader import StreamReader

from services.sources.mcap_reader import Recording
from shared import messages as m
from shared.procs import wait_for
from tests.samples import bgr_frame

KEY = "vm/cam0/frame"


def publish_noise(session: zenoh.Session, stop: threading.Event, period_s: float = 0.02) -> None:
    """Incompressible 320x240 frames with rising seqs, so that chunks fill at a known pace."""
    pub = session.declare_publisher(KEY, encoding=zenoh.Encoding(m.Frame.wire_encoding()))
    rng = np.random.default_rng(0)
    seq = 0
    while not stop.wait(period_s):
        noise = rng.integers(0, 256, (240, 320, 3), np.uint8)
        pub.put(m.encode(bgr_frame(noise, seq=seq, stamp_ns=time.time_ns())))
        seq += 1


def start_recording(mesh, out, *args):
    rec = mesh.start("record", "record", str(out), KEY, "--images", "raw", "--exact", *args)
    mesh.wait_ready("tool", "*", proc=rec)
    stop = threading.Event()
    thread = threading.Thread(target=publish_noise, args=(mesh.session, stop), daemon=True)
    thread.start()
    return rec, stop, thread


def frame_seqs(entries) -> list[int]:
    return [m.decode(e.data, m.Frame).seq for e in entries if e.topic == KEY]


def assert_contiguous(seqs: list[int]) -> None:
    assert seqs and seqs == list(range(seqs[0], seqs[0] + len(seqs))), seqs[:20]


def test_a_killed_recorder_leaves_a_file_readable_up_to_its_last_complete_chunk(mesh, tmp_path):
    out = tmp_path / "crash.mcap"
    rec, stop, thread = start_recording(mesh, out, "--chunk-kb", "256", "--compression", "lz4")
    try:
        wait_for(lambda: out.exists() and out.stat().st_size > 2_500_000, 30, what="the recording grows")
        rec.kill9()
    finally:
        stop.set()
        thread.join(5)
    with open(out, "rb") as f:
        with pytest.raises((McapError, EOFError, ValueError)):  # no footer: never finished
            make_reader(f).get_summary()
        f.seek(0)
        recovered = []
        with pytest.raises((McapError, EOFError, ValueError)):  # the chunk being written is cut off
            for _, channel, message in NonSeekingReader(f).iter_messages(log_time_order=False):
                if channel.topic == KEY:
                    recovered.append(m.decode(message.data, m.Frame).seq)
        f.seek(0)
        with pytest.raises(McapError):  # where the readable part ends: the chunk being written
            for _ in StreamReader(f, emit_chunks=True).records:
                pass
        readable = f.tell()
    size = out.stat().st_size
    print(f"kill -9 at {size} bytes: {len(recovered)} frames recovered, readable up to {readable}")
    # Each chunk holds one frame twice (exact + sensor_msgs/Image): 460 kB. All but the last one
    # are whole and read; what is lost is less than one chunk.
    assert len(recovered) >= 3 and size - readable < 600_000
    assert_contiguous(recovered)
    rec_view = Recording(out)  # what play and the replay source see: the same frames
    assert rec_view.truncated and frame_seqs(rec_view.messages()) == recovered


def test_split_files_are_each_valid_and_in_order_and_ctrl_c_finishes_them(mesh, tmp_path):
    folder = tmp_path / "split"
    rec, stop, thread = start_recording(mesh, folder, "--split-size", "1")
    try:
        wait_for(lambda: len(list(folder.glob("*.mcap"))) >= 3, 30, what="three files")
        rec.popen.send_signal(signal.SIGINT)
        assert rec.wait(10) == 0, rec.log()
    finally:
        stop.set()
        thread.join(5)
    files = sorted(folder.glob("*.mcap"), key=lambda p: int(p.stem.rpartition("_")[2]))
    assert [p.name for p in files] == [f"split_{i}.mcap" for i in range(len(files))]
    seqs = []
    for path in files:
        with open(path, "rb") as f:
            reader = make_reader(f)
            assert reader.get_summary() is not None, f"{path} is finished"
            seqs += [m.decode(msg.data, m.Frame).seq for _, ch, msg in reader.iter_messages(topics=[KEY])]
    assert_contiguous(seqs)
    whole = Recording(folder)
    assert not whole.truncated and frame_seqs(whole.messages()) == seqs


def test_an_existing_output_is_a_usage_error(tmp_path):
    from tests.harness import Proc, visionmesh

    out = tmp_path / "there.mcap"
    out.write_bytes(b"")
    proc = Proc("record", visionmesh("record", str(out), "--no-multicast-scouting"), tmp_path)
    assert proc.wait(30) == 2
    assert "exists" in proc.log()


def test_jpeg_images_are_encoded_once_for_both_channels(mesh, tmp_path):
    out = tmp_path / "jpeg.mcap"
    rec = mesh.start("record", "record", str(out), KEY, "--images", "jpeg", "--exact", "--compression", "none")
    mesh.wait_ready("tool", "*", proc=rec)
    stop = threading.Event()
    thread = threading.Thread(target=publish_noise, args=(mesh.session, stop, 0.05), daemon=True)
    thread.start()
    try:
        wait_for(lambda: out.exists() and out.stat().st_size > 1_000_000, 30, what="some frames")
    finally:
        stop.set()
        thread.join(5)
    rec.popen.send_signal(signal.SIGINT)
    assert rec.wait(10) == 0, rec.log()
    from shared import rosmsg

    exact, compressed = {}, {}
    for entry in Recording(out).messages([KEY, "/cam0/image_raw/compressed"]):
        if entry.topic == KEY:
            frame = m.decode(entry.data, m.Frame)
            assert frame.encoding == "jpeg" and (frame.width, frame.height) == (320, 240)
            exact[frame.stamp_ns] = bytes(frame.data)
        else:
            msg = rosmsg.deserialize(entry.data, entry.schema)
            compressed[rosmsg.stamp_ns(msg)] = bytes(msg.data)
    assert exact and exact == compressed
