import pytest

from services.camera.service import CameraSettings, validate
from shared.settings import UsageError, add_flags, load, new_parser


def parse(*argv):
    parser = new_parser("t", "t")
    add_flags(parser, CameraSettings)
    return parser.parse_args(list(argv))


def test_defaults():
    s = load(CameraSettings, "camera", parse(), env={})
    assert s.camera_id == "cam0" and s.flow == "live" and s.loop and s.prefix == "vm"


def test_layers_toml_then_env_then_flags(tmp_path):
    toml = tmp_path / "s.toml"
    toml.write_text('prefix = "site"\n[camera]\ncamera_id = "front"\nfps = 5\njpeg_quality = 70\n')
    env = {"VISIONMESH_SETTINGS": str(toml), "VISIONMESH_FPS": "12", "VISIONMESH_CONNECT": "tcp/a:1,tcp/b:2"}
    s = load(CameraSettings, "camera", parse("--jpeg-quality", "80", "--no-loop"), env=env)
    assert s.prefix == "site" and s.camera_id == "front"  # toml
    assert s.fps == 12.0 and s.connect == ["tcp/a:1", "tcp/b:2"]  # env over toml
    assert s.jpeg_quality == 80 and s.loop is False  # flags over all


def test_repeated_list_flags():
    s = load(CameraSettings, "camera", parse("-e", "tcp/a:1", "-e", "tcp/b:2"), env={})
    assert s.connect == ["tcp/a:1", "tcp/b:2"]


@pytest.mark.parametrize(
    "argv, env, message",
    [
        (["--jpeg-quality", "500"], {}, "jpeg_quality: Expected `int` <= 100"),
        (["--fps", "fast"], {}, "fps: Expected `float | null`"),
        ([], {"VISIONMESH_MAX_FRAMES": "-3"}, "max_frames: Expected `int` >= 0"),
    ],
)
def test_invalid_values_name_the_field(argv, env, message):
    with pytest.raises(UsageError) as err:
        load(CameraSettings, "camera", parse(*argv), env=env)
    assert message in str(err.value) and "\n" not in str(err.value)


def test_unknown_setting_and_bad_toml(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[camera]\nframerate = 3\n")
    with pytest.raises(UsageError) as err:
        load(CameraSettings, "camera", parse("--settings", str(bad)), env={})
    assert str(err.value) == f"{bad}: [camera]: unknown key 'framerate'"
    broken = tmp_path / "broken.toml"
    broken.write_text("camera_id = \n")
    with pytest.raises(UsageError, match="malformed TOML"):
        load(CameraSettings, "camera", parse("--settings", str(broken)), env={})


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--fps", "-1"], "fps: -1 must be > 0"),
        (["--fps", "0"], "needs --flow lossless"),
        (["--camera-id", "a/b"], "invalid camera id"),
        (["--resize", "big"], "resize"),
    ],
)
def test_semantic_checks(argv, message):
    with pytest.raises(UsageError, match=message):
        validate(load(CameraSettings, "camera", parse(*argv), env={}))


def test_every_unknown_key_of_the_file_at_once(tmp_path):
    toml = tmp_path / "s.toml"
    toml.write_text(
        'colour = 1\n[tracker]\nresize = "2x2"\n[camra]\nfps = 1\n[[cameras]]\nsource = "a.mp4"\n[[cameras]]\nfsp = 2\n'
    )
    with pytest.raises(UsageError) as err:
        load(CameraSettings, "camera", parse("--settings", str(toml)), env={})
    lines = str(err.value).splitlines()
    assert lines == [
        f"{toml}: top level: unknown key 'colour' (no service has this setting)",
        f"{toml}: [tracker]: unknown key 'resize'",
        f"{toml}: unknown table [camra] (tables: " + lines[2].split("(tables: ")[1],
        f"{toml}: [[cameras]] #2: unknown key 'fsp'",
    ]


def test_top_level_keys_reach_only_the_services_that_have_them(tmp_path):
    from services.tracker.service import TrackerSettings
    from shared.settings import new_parser as parser_for

    toml = tmp_path / "s.toml"
    toml.write_text('resize = "320x180"\nprefix = "site"\n[[cameras]]\ncamera_id = "side"\n')
    env = {"VISIONMESH_SETTINGS": str(toml)}
    cam = load(CameraSettings, "camera", parse(), env=env)
    assert cam.resize == "320x180" and cam.prefix == "site" and cam.camera_id == "cam0"
    entry = load(CameraSettings, "camera", parse(), env={**env, "VISIONMESH_SETTINGS_CAMERA": "0"})
    assert entry.camera_id == "side" and entry.resize == "320x180"
    tracker_parser = parser_for("t", "t")
    add_flags(tracker_parser, TrackerSettings)
    assert load(TrackerSettings, "tracker", tracker_parser.parse_args([]), env=env).prefix == "site"


def test_help_shows_each_default_once():
    parser = new_parser("t", "t")
    add_flags(parser, CameraSettings)
    text = " ".join(parser.format_help().split())
    assert text.count("(default: 'cam0'") == 1 and "(default: None)" not in text


def test_up_cameras_from_the_file_and_the_flags(tmp_path):
    from services.up.cameras import CameraPlan, cameras
    from services.up.launcher import UpSettings
    from services.up.preflight import Problems

    one = tmp_path / "one.toml"
    one.write_text('[camera]\nsource = "synthetic"\ncamera_id = "door"\n')
    assert cameras(UpSettings(), str(one), Problems()) == [CameraPlan("door", "synthetic")]
    assert cameras(UpSettings(source="synthetic:64x48"), str(one), Problems())[0].source == "synthetic:64x48"
    two = tmp_path / "two.toml"
    two.write_text('[[cameras]]\nsource = "synthetic"\n[[cameras]]\ncamera_id = "b"\nsource = "synthetic:8x8"\n')
    assert cameras(UpSettings(), str(two), Problems()) == [
        CameraPlan("cam0", "synthetic", 0),
        CameraPlan("b", "synthetic:8x8", 1),
    ]
    flags = cameras(UpSettings(source=["synthetic", "synthetic:8x8"]), "", Problems())
    assert [c.camera_id for c in flags] == ["cam0", "cam1"]
    dup = tmp_path / "dup.toml"
    dup.write_text('[[cameras]]\ncamera_id = "x"\nsource = "synthetic"\n' * 2)
    problems = Problems()
    cameras(UpSettings(), str(dup), problems)
    assert problems == ["invalid setting camera_id: x, x are not all different"]
