"""``visionmesh up --motion``: the motion stage is started and every detector is gated."""

from __future__ import annotations

import msgspec
import pytest

from services.up.launcher import UpSettings, plan
from shared.settings import UsageError


def test_up_motion_starts_the_stage_and_gates_the_detectors(shared_data):
    source = str(shared_data / "videos" / "one-by-one-person-detection.mp4")
    s = msgspec.convert(
        {"source": source, "motion": True, "replicas": 2, "motion_args": "--filters gray,canny:50:150"}, UpSettings
    )
    children = {c.name: c.argv for c in plan(s)[0]}
    assert children["motion"][3:5] == ["motion", "--instance"]
    assert children["motion"][-2:] == ["--filters", "gray,canny:50:150"]
    assert all("--motion-gate" in children[f"detector-{i}"] for i in range(2))
    plain = {c.name: c.argv for c in plan(msgspec.convert({"source": source}, UpSettings))[0]}
    assert "motion" not in plain and "--motion-gate" not in plain["detector-0"]


def test_up_motion_is_live_only(shared_data):
    source = str(shared_data / "videos" / "one-by-one-person-detection.mp4")
    with pytest.raises(UsageError, match="lossless"):
        plan(msgspec.convert({"source": source, "motion": True, "flow": "lossless"}, UpSettings))
