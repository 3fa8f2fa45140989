"""#26: the crash-loop rule catches slow loops: 5 failed starts in a row end the child, however
far apart they are (a tracker that failed every 23-31 s never tripped "5 in 60 s")."""

from __future__ import annotations

import sys

from services.up.supervisor import Child, Supervisor
from shared.procs import wait_for

FAILS = [sys.executable, "-c", "import sys; sys.exit(1)"]
FAILS_LATER = [sys.executable, "-c", "import sys, time; time.sleep(0.6); sys.exit(1)"]


def _supervisor(child: Child, **kwargs) -> Supervisor:
    # restart_window_s tiny: no two restarts are ever "within the window", as when they come
    # 25 s apart against 60 s; only the failed-starts rule can end the loop.
    return Supervisor([child], max_backoff_s=0.05, restart_window_s=1e-6, **kwargs)


def _run_until_given_up(sup: Supervisor, child: Child, beat_state: str | None, timeout_s: float = 120) -> bool:
    sup.start([child.name])
    ended: list[Child] = []

    def done() -> bool:
        if beat_state is not None and child.proc is not None:
            sup.heartbeat(child.name, state=beat_state)
        ended.extend(sup.poll())
        return bool(ended) or child.restarts >= 8

    try:
        wait_for(done, timeout_s, step=0.02)
    finally:
        sup.stop_all(timeout_s=2.0)
    return child.gave_up


def test_five_failed_starts_in_a_row_give_up_whatever_their_spacing():
    child = Child("tracker", FAILS)
    sup = _supervisor(child)
    assert _run_until_given_up(sup, child, None)
    assert (child.restarts, child.failed_starts) == (4, 5)  # the first start and 4 restarts


def test_a_child_that_stays_starting_still_counts_as_a_failed_start():
    """Heartbeats that say 'starting' (a compile, a model load) are not a successful start."""
    child = Child("tracker", FAILS_LATER)
    sup = _supervisor(child, stable_after_s=0.1)
    assert _run_until_given_up(sup, child, "starting")
    assert child.failed_starts == 5


def test_a_start_that_was_up_for_a_while_resets_the_count():
    child = Child("camera", FAILS_LATER)
    sup = _supervisor(child, stable_after_s=0.1)
    assert not _run_until_given_up(sup, child, "ready")
    assert child.restarts >= 8 and child.failed_starts == 0
