"""The guards of shared/service.py: a Rust panic (a BaseException) is counted and survived,
Ctrl-C and exits pass, and a worker that cannot carry on ends its process with status 70."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest
import zenoh

from shared.service import EXIT_WORKER_DIED, Service
from shared.settings import CommonSettings, UsageError
from shared.zsession import closed_config
from tests.harness import REPO

CLOSED = CommonSettings(multicast_scouting=False, instance="guard-test")


def _session() -> zenoh.Session:
    return zenoh.open(closed_config(cfg=["listen/endpoints:[]"]))  # listens nowhere


class PanicException(BaseException):
    """Stands in for pyo3_runtime.PanicException, which exists only after a real panic."""


@pytest.fixture
def svc():
    with _session() as session:
        service = Service(session, "tool", CLOSED)
        yield service
        service.close()


def test_guard_counts_a_panic_and_carries_on(svc):
    with svc.guard("publish"):
        raise PanicException("called `Result::unwrap()` on an `Err` value")
    with svc.guard("publish"):
        raise ValueError("bad")
    assert svc.counters["publish_errors"] == 2
    assert svc.counters["panics"] == 1
    assert "publish" in svc.info["last_error"]


@pytest.mark.parametrize("exc", [KeyboardInterrupt, SystemExit])
def test_guard_lets_interrupts_through(svc, exc):
    with pytest.raises(exc), svc.guard("publish"):
        raise exc()


def test_a_bad_instance_is_a_usage_error():
    with _session() as session, pytest.raises(UsageError, match="invalid instance"):
        Service(session, "tool", CommonSettings(instance="a/b"))


def test_a_worker_that_cannot_carry_on_exits_the_process():
    code = textwrap.dedent("""
        import threading, zenoh
        from shared.service import Service
        from shared.settings import CommonSettings
        from shared.zsession import closed_config
        session = zenoh.open(closed_config(cfg=["listen/endpoints:[]"]))
        svc = Service(session, "tool", CommonSettings(instance="dies"))
        def step():
            raise RuntimeError("always")
        svc.worker("work", step, max_failures=3)
        threading.Event().wait(20)
    """)
    result = subprocess.run(
        [sys.executable, "-c", code], check=False, cwd=REPO, capture_output=True, text=True, timeout=30
    )
    assert result.returncode == EXIT_WORKER_DIED, result.stderr[-2000:]
    assert "worker work failed 3 times in a row" in result.stderr
