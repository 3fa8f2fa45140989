"""A full state folder is an error, never a hang (#26).

The tracker's state folder is a 64 kB tmpfs mounted for this test. Once the tracker is ready the
rest of it is filled, and frames come: the next checkpoint or journal write fails. The tracker
must then publish ``state: error`` with ``info["error"] = "state folder full: <path>: ..."`` and
exit 70, so that the supervisor restarts it (and gives up by its policy), instead of carrying
on with events that were never kept, as it did (tracking froze for 6.4 minutes).
"""

from __future__ import annotations

import errno
import subprocess
import threading

import pytest
import zenoh

from shared import messages as m
from shared.procs import wait_for

from .test_bad_state_process import detections, start_tracker


def mount_tmpfs(folder, size: str = "64k") -> None:
    folder.mkdir()
    try:
        done = subprocess.run(
            ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(folder)], capture_output=True, text=True
        )
    except OSError as exc:
        pytest.skip(f"cannot mount a small tmpfs for the state folder: {exc}")
    if done.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs for the state folder: {done.stderr.strip() or done.returncode}")


def fill(folder) -> None:
    """Take every free byte of ``folder``'s file system."""
    with open(folder / "filler", "wb", buffering=0) as f:
        try:
            while True:
                f.write(b"\0" * 4096)
        except OSError as exc:
            assert exc.errno == errno.ENOSPC, exc


@pytest.mark.timeout(300)
def test_full_state_folder_is_an_error_and_exit_70(mesh, tmp_path):
    state_dir = tmp_path / "state"
    mount_tmpfs(state_dir)
    statuses: list[m.Status] = []
    lock = threading.Lock()

    def on_status(sample: zenoh.Sample) -> None:
        with lock:
            statuses.append(m.decode(sample.payload.to_bytes(), m.Status))

    sub = mesh.session.declare_subscriber("vm/svc/tracker/trk/status", on_status)
    proc = None
    try:
        proc = start_tracker(mesh, state_dir, "--checkpoint-interval-s", "0.1")
        fill(state_dir)
        pub = mesh.session.declare_publisher(
            "vm/cam0/detections", encoding=zenoh.Encoding(m.Detections.wire_encoding())
        )
        seqs = iter(range(100_000))
        assert wait_for(lambda: pub.put(m.encode(detections(next(seqs)))) or not proc.alive(), 60, 0.05), (
            proc.log_tail()
        )
        pub.undeclare()
        assert proc.popen.wait(30) == 70, proc.log_tail()
        with lock:
            errors = [s for s in statuses if s.state == "error"]
        assert errors, [s.state for s in statuses]
        reason = errors[-1].info.get("error", "")
        assert reason.startswith(f"state folder full: {state_dir}: "), errors[-1].info
        assert "No space left on device" in reason
        assert "state folder full" in proc.log()
    finally:
        sub.undeclare()
        if proc is not None:
            proc.stop()
        subprocess.run(["umount", str(state_dir)], check=False)
