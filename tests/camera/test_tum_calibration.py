"""#26: a TUM folder's camera_info.json feeds geometry: garbage, a depth scale that is not a
scale, or intrinsics no lens has are one-line UsageErrors when the folder is opened."""

from __future__ import annotations

import json

import pytest

from services.sources.source import open_source
from shared.settings import UsageError
from tests.camera.test_media_time import stamps_from, tum_folder


@pytest.mark.parametrize(
    "text",
    [
        "{not json",
        "[1, 2]",
        json.dumps({"depth_scale": 0}),
        json.dumps({"depth_scale": -5000}),
        json.dumps({"depth_scale": "lots"}),
        '{"depth_scale": NaN}',
        '{"depth_scale": Infinity}',
        json.dumps({"fx": 1e-320, "fy": 525, "cx": 32, "cy": 24, "width": 64, "height": 48}),
        '{"fx": 525, "fy": 525, "cx": Infinity, "cy": 24, "width": 64, "height": 48}',
    ],
)
def test_a_bad_calibration_is_a_usage_error(tmp_path, text):
    folder = tum_folder(tmp_path / "seq", stamps_from("1305031102.175304", 2), listed=False)
    (folder / "camera_info.json").write_text(text)
    with pytest.raises(UsageError) as err:
        open_source(str(folder))
    assert "\n" not in str(err.value)


def test_a_good_calibration_is_taken(tmp_path):
    folder = tum_folder(tmp_path / "seq", stamps_from("1305031102.175304", 2), listed=False)
    meta = {"depth_scale": 1000, "fx": 60.0, "fy": 61.0, "cx": 31.5, "cy": 23.5, "width": 64, "height": 48}
    (folder / "camera_info.json").write_text(json.dumps(meta))
    src = open_source(str(folder))
    assert (src.scale, src.camera_info.fx, src.camera_info.fy) == (1000.0, 60.0, 61.0)
