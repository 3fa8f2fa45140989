"""The detector layout rule (services/detector/layout.py), and both of its users."""

from __future__ import annotations

import pytest

from services.detector.layout import MAX_WORKERS, layout
from services.detector.service import DetectorSettings, threads_for, workers_for
from services.up.launcher import detector_layout
from shared.procs import usable_cpus


@pytest.mark.parametrize("cpus", [1, 2, 3, 4, 8, 12, 16, 64])
@pytest.mark.parametrize("replicas", [1, 2, 3, 5])
@pytest.mark.parametrize("flow", ["live", "lossless"])
@pytest.mark.parametrize("beside", [False, True])
def test_never_more_threads_than_cores(flow, replicas, cpus, beside):
    workers, threads = layout(flow, replicas, cpus, beside_pipeline=beside)
    assert 1 <= workers <= MAX_WORKERS and threads >= 0
    if threads:  # 0 is onnxruntime's default, given only to a lone live detector
        assert replicas * workers * threads <= max(cpus, replicas)


def test_lossless_one_single_threaded_frame_per_core():
    assert layout("lossless", 1, 2) == (2, 1)
    assert layout("lossless", 2, 8) == (4, 1)
    assert layout("lossless", 3, 2) == (1, 1)  # more replicas than cores: one each
    assert layout("lossless", 1, 2, beside_pipeline=True) == (2, 1)  # no core left over


def test_lossless_past_max_workers_the_cores_become_threads():
    assert layout("lossless", 1, 4 * MAX_WORKERS) == (MAX_WORKERS, 4)


def test_live_one_frame_on_the_share():
    assert layout("live", 1, 4) == (1, 0)  # alone: onnxruntime's own default
    assert layout("live", 2, 8) == (1, 4)
    assert layout("live", 1, 4, beside_pipeline=True) == (1, 3)  # a core for the others
    assert layout("live", 2, 9, beside_pipeline=True) == (1, 4)
    assert layout("live", 1, 1, beside_pipeline=True) == (1, 1)


def test_fixed_workers_share_the_cores():
    assert layout("live", 1, 8, workers=4) == (4, 2)
    assert layout("lossless", 1, 8, workers=2) == (2, 4)
    assert layout("live", 1, 2, workers=4) == (4, 1)


@pytest.mark.parametrize("flow", ["live", "lossless"])
def test_the_detector_defaults_and_up_follow_the_rule(flow):
    cpus = usable_cpus()
    workers, threads = layout(flow, 1, cpus)
    s = DetectorSettings(flow=flow)
    assert (workers_for(s), threads_for(s) or 0) == (workers, threads)
    assert detector_layout(flow, 2) == layout(flow, 2, cpus, beside_pipeline=True)


def test_explicit_flags_win():
    s = DetectorSettings(flow="lossless", workers=3, threads=2)
    assert (workers_for(s), threads_for(s)) == (3, 2)
