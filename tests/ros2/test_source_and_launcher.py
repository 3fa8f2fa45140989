"""The ros2: source spec and how ``up --ros2`` wires the bridge and the source to the robot."""

from __future__ import annotations

import pytest

from services.sources.ros2_topic import parse_spec, with_endpoint
from services.up.launcher import UpSettings, plan
from shared.settings import UsageError


def test_spec_defaults_and_options(monkeypatch):
    monkeypatch.delenv("ROS_DOMAIN_ID", raising=False)
    spec = parse_spec("ros2:/camera/image_raw")
    assert (spec.topic, spec.endpoints, spec.domain, spec.distro) == (
        "/camera/image_raw",
        ("tcp/localhost:7447",),
        0,
        "jazzy",
    )
    assert spec.typename == "sensor_msgs/msg/Image" and spec.mode == "client"
    assert parse_spec("ros2:/c?mode=peer").mode == "peer"
    assert parse_spec("ros2:/camera/image_raw/compressed").typename == "sensor_msgs/msg/CompressedImage"
    monkeypatch.setenv("ROS_DOMAIN_ID", "42")
    spec = parse_spec("ros2:camera/image?endpoint=tcp/10.0.0.2:7447,tcp/10.0.0.3:7447&distro=humble&type=compressed")
    assert spec.topic == "/camera/image" and spec.domain == 42 and spec.distro == "humble"
    assert spec.endpoints == ("tcp/10.0.0.2:7447", "tcp/10.0.0.3:7447")
    assert spec.typename == "sensor_msgs/msg/CompressedImage"


@pytest.mark.parametrize(
    "bad",
    [
        "ros2:/cam/image?color=1",
        "ros2:/cam/image?distro=foxy",
        "ros2:/0cam",
        "ros2:/cam?endpoint=nowhere",
        "ros2:/cam?type=h264",
        "ros2:/cam?domain=x",
        "ros2:/cam?mode=router",
    ],
)
def test_bad_specs_are_usage_errors(bad):
    with pytest.raises(UsageError):
        parse_spec(bad)


def test_with_endpoint_keeps_a_given_one():
    assert with_endpoint("ros2:/cam/image_raw", "tcp/1.2.3.4:7447") == ("ros2:/cam/image_raw?endpoint=tcp/1.2.3.4:7447")
    assert with_endpoint("ros2:/c?distro=humble", "tcp/h:1") == "ros2:/c?distro=humble&endpoint=tcp/h:1"
    assert with_endpoint("ros2:/c?endpoint=tcp/a:1", "tcp/h:1") == "ros2:/c?endpoint=tcp/a:1"
    assert with_endpoint("demo.mp4", "tcp/h:1") == "demo.mp4"


def test_up_ros2_starts_the_bridge_connected_to_the_robot():
    s = UpSettings(services=["tracker"], ros2="tcp/10.0.0.2:7447", ros2_args="--distro humble")
    children, _, _ = plan(s)
    (bridge,) = [c for c in children if c.name == "ros2"]
    argv = bridge.argv
    assert argv[argv.index("-m") + 2] == "ros2"
    assert argv[-4:] == ["--robot", "tcp/10.0.0.2:7447", "--distro", "humble"]
    with pytest.raises(UsageError):
        plan(UpSettings(services=["tracker"], ros2="10.0.0.2"))
    assert not [c for c in plan(UpSettings(services=["tracker"]))[0] if c.name == "ros2"]
