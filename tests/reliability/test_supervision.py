"""The supervisor's watchdogs and `up`'s process hygiene, with real processes.

- a child that stops advancing while work waits is restarted, even with a live heartbeat;
- a slow start (a model load) is left alone within the start-up grace, and killed after it;
- a crash loop backs off and is given up on;
- children die with `up`, even when it is killed -9; signals in quick succession stop it cleanly.
"""

import json
import os
import random
import signal
import sys
import time

import psutil
import pytest

from services.up.supervisor import Child, Supervisor
from shared.procs import wait_for
from tests.harness import Proc, free_port, visionmesh
from tests.reliability.lossless_run import demo_up

SLEEPER = [sys.executable, "-c", "import time; time.sleep(120)"]


def run_until(sup: Supervisor, predicate, timeout: float, beat=None):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if beat is not None:
            beat()
        sup.poll()
        if predicate():
            return True
        time.sleep(0.05)
    return False


@pytest.fixture
def supervisors():
    made = []
    yield made.append
    for sup in made:
        sup.stop_all(timeout_s=2)


def test_no_progress_with_work_waiting_restarts_the_child(supervisors):
    child = Child("worker", SLEEPER)
    sup = Supervisor([child], stuck_after_s=1.0)
    supervisors(sup)
    sup.start(["worker"])
    first = child.pid
    # Heartbeats go on, work waits, and the work counter never moves: a stuck worker.
    assert run_until(
        sup,
        lambda: child.pid not in (None, first),
        10,
        beat=lambda: sup.heartbeat("worker", work_done=7, work_waiting=3),
    )
    assert child.restarts == 1


def test_progress_or_an_empty_queue_is_not_stuck(supervisors):
    child = Child("worker", SLEEPER)
    sup = Supervisor([child], stuck_after_s=0.5)
    supervisors(sup)
    sup.start(["worker"])
    done = iter(range(10**6))
    t0 = time.monotonic()
    while time.monotonic() - t0 < 2.0:  # advancing with work waiting, then idle with none
        sup.heartbeat("worker", work_done=next(done), work_waiting=5)
        sup.poll()
        time.sleep(0.05)
    while time.monotonic() - t0 < 4.0:
        sup.heartbeat("worker", work_done=1, work_waiting=0)
        sup.poll()
        time.sleep(0.05)
    assert child.restarts == 0 and child.proc is not None


def test_start_up_grace_then_the_child_is_killed(supervisors):
    child = Child("loader", SLEEPER)
    sup = Supervisor([child], stuck_after_s=0.5, startup_grace_s=2.0)
    supervisors(sup)
    sup.start(["loader"])
    first = child.pid
    # No heartbeat yet: far past stuck_after_s, still within the grace, it is left alone.
    assert not run_until(sup, lambda: child.pid != first, 1.5)
    assert run_until(sup, lambda: child.pid not in (None, first), 10)


def test_a_crash_loop_backs_off_and_is_given_up(supervisors):
    child = Child("crasher", [sys.executable, "-c", "raise SystemExit(1)"])
    sup = Supervisor([child], max_restarts=3, restart_window_s=60)
    supervisors(sup)
    sup.start(["crasher"])
    assert run_until(sup, lambda: child.gave_up, 30)
    finished = [c for c in sup.children.values() if c.gave_up]
    assert finished == [child] and child.restarts == 3 and child.backoff_s == 4.0


def test_a_stalled_detector_is_restarted_and_the_run_stays_exact(shared_data, tmp_path):
    marker = tmp_path / "stall-once"
    marker.touch()
    env = {"VISIONMESH_FAULTS": "detector.stall_after=40", "VISIONMESH_FAULTS_ONCE": str(marker)}
    summary = tmp_path / "summary.json"
    up = Proc(
        "up",
        demo_up(shared_data, "--camera-args", "--end-frame 150", "--watchdog-s", "3", "--summary-json", str(summary)),
        tmp_path,
        env,
    )
    try:
        assert up.popen.wait(timeout=180) == 0, up.log()[-3000:]
    finally:
        up.stop()
    assert not marker.exists(), "the fault never fired"
    assert "made no progress" in up.log()
    cam = json.loads(summary.read_text())["cameras"]["cam0"]
    assert (cam["frames_in"], cam["frames_detected"], cam["frames_tracked"]) == (150, 150, 150)


def test_a_slow_model_load_is_not_killed(shared_data, tmp_path):
    marker = tmp_path / "slow-once"
    marker.touch()
    env = {"VISIONMESH_FAULTS": "detector.load_delay_s=30", "VISIONMESH_FAULTS_ONCE": str(marker)}
    up = Proc("up", demo_up(shared_data, "--camera-args", "--end-frame 30", "--watchdog-s", "3"), tmp_path, env)
    try:
        assert up.popen.wait(timeout=180) == 0, up.log()[-3000:]
    finally:
        up.stop()
    assert not marker.exists()
    assert "killing" not in up.log() and "restarting" not in up.log(), up.log()[-3000:]


def _up(tmp_path, shared_data, name="up"):
    return Proc(
        name,
        visionmesh(
            "up",
            "--source",
            "synthetic",
            "--assets",
            str(shared_data),
            "--http",
            "",
            "--quiet",
            "--listen",
            f"tcp/127.0.0.1:{free_port()}",
        ),
        tmp_path,
    )


def _descendants(pid: int) -> list[psutil.Process]:
    try:
        return psutil.Process(pid).children(recursive=True)
    except psutil.NoSuchProcess:
        return []


def test_sigkill_of_up_leaves_no_child(tmp_path, shared_data):
    up = _up(tmp_path, shared_data)
    try:
        kids = wait_for(lambda: (k := _descendants(up.pid)) and len(k) >= 4 and k, 60)
        assert kids, up.log()
        os.kill(up.pid, signal.SIGKILL)
        gone, alive = psutil.wait_procs(kids, timeout=2)
        assert not alive, [p.cmdline() for p in alive]
    finally:
        up.stop()


@pytest.mark.parametrize("signals", [(signal.SIGTERM, signal.SIGTERM), (signal.SIGINT, signal.SIGTERM)])
def test_signals_close_together_stop_everything(tmp_path, shared_data, signals):
    """Many runs, each signalled twice within a millisecond at a random moment of its life."""
    rng = random.Random(7)
    for i in range(20):
        up = _up(tmp_path, shared_data, f"up{i}")
        try:
            time.sleep(rng.uniform(0.0, 2.5))  # any moment: starting, running
            kids = _descendants(up.pid)
            for sig in signals:
                os.kill(up.pid, sig)
            up.popen.wait(timeout=5)
            gone, alive = psutil.wait_procs(kids, timeout=1)
            assert not alive, f"run {i}: {[p.pid for p in alive]} left"
        finally:
            up.stop()
