"""up hands each child its settings as one encoded object, which the child decodes instead of
parsing flags again (shared.settings.hand_over / load)."""

from __future__ import annotations

import msgspec
import pytest

from shared.settings import HANDED_ENV, CommonSettings, UsageError, hand_over, load


class Small(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    fps: float | None = None
    names: list[str] = []


def test_a_handed_object_is_the_settings_whole():
    env = {HANDED_ENV: hand_over("camera", Small(fps=2.5, names=["a", "b"])), "VISIONMESH_FPS": "9"}
    assert load(Small, "camera", env=env) == Small(fps=2.5, names=["a", "b"])  # not merged with the env


def test_an_object_for_another_table_is_not_taken():
    env = {HANDED_ENV: hand_over("tracker", Small(fps=2.5)), "VISIONMESH_FPS": "9"}
    assert load(Small, "camera", env=env) == Small(fps=9.0)


@pytest.mark.parametrize(
    "raw",
    ['{"table": "camera", "settings": {"fps": "fast"}}', '{"table": "camera", "settings": {"nope": 1}}', "{not json"],
)
def test_a_bad_object_is_one_usage_error(raw):
    with pytest.raises(UsageError, match=HANDED_ENV):
        load(Small, "camera", env={HANDED_ENV: raw})


def test_the_object_leaves_the_environment_once_read(monkeypatch):
    """A process the child starts must not take its parent's settings for its own."""
    monkeypatch.setenv(HANDED_ENV, hand_over("router", CommonSettings(prefix="site")))
    import os

    assert load(CommonSettings, "router").prefix == "site"
    assert HANDED_ENV not in os.environ


def test_every_child_of_plan_gets_its_own_checked_settings(shared_data):
    from services.up.launcher import UpSettings, plan
    from shared import registry

    s = UpSettings(source="synthetic", assets=str(shared_data), flow="lossless", replicas=2, fps=0)
    children, _, ports = plan(s)
    assert [c.name for c in children] == ["cam0", "detector-0", "detector-1", "tracker", "monitor"]
    for child in children:
        service = child.argv[3]
        assert child.environment[HANDED_ENV] == child.settings
        settings = load(registry.settings_class(service), service, env={HANDED_ENV: child.settings})
        assert settings.instance == child.name and settings.listen == [f"tcp/127.0.0.1:{ports[child.name]}"]
        assert sorted(settings.connect) == sorted(f"tcp/127.0.0.1:{p}" for n, p in ports.items() if n != child.name)
        if service == "camera":
            assert (settings.source, settings.flow, settings.fps) == ("synthetic", "lossless", 0)
        if service == "detector":
            assert settings.flow == "lossless" and settings.workers >= 1
