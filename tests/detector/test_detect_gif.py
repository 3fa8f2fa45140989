"""`visionmesh detect` reads an animated GIF (a multi-frame image) as a video."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from services.detector.model import load_model

from .test_detect_cli import detect


def test_animated_gif_frames_are_detected_one_by_one(tmp_path, shared_data, yolox_model):
    image = pytest.importorskip("PIL.Image")  # an independent GIF encoder and decoder
    names = ("000000000139.jpg", "000000006894.jpg", "000000001675.jpg")
    rgb = [
        cv2.cvtColor(cv2.resize(cv2.imread(str(shared_data / "images" / n)), (320, 240)), cv2.COLOR_BGR2RGB)
        for n in names
    ]
    gif = tmp_path / "clip.gif"
    frames = [image.fromarray(f) for f in rgb]
    frames[0].save(gif, save_all=True, append_images=frames[1:], duration=200, loop=0)
    proc = detect(gif, "--model", yolox_model)
    assert proc.returncode == 0, proc.stderr
    records = [json.loads(line) for line in proc.stdout.splitlines() if line.strip()]
    assert [r["frame"] for r in records] == [1, 2, 3]
    assert all(r["image"] == str(gif) and (r["width"], r["height"]) == (320, 240) for r in records)
    det = load_model(yolox_model)
    with image.open(gif) as im:
        for i, r in enumerate(records):
            im.seek(i)
            bgr = cv2.cvtColor(np.asarray(im.convert("RGB")), cv2.COLOR_RGB2BGR)
            assert r["detections"] == det.detect(bgr).to_list()
    assert "elephant" in {d["label"] for d in records[1]["detections"]}
    # a one-frame GIF is still an image
    frames[0].save(tmp_path / "one.gif")
    proc = detect(tmp_path / "one.gif", "--model", yolox_model)
    assert proc.returncode == 0, proc.stderr
    assert "frame" not in json.loads(proc.stdout.splitlines()[0])


def test_a_gif_and_an_mp4_of_one_stem_keep_their_own_annotated_videos(tmp_path, shared_data, yolox_model):
    image = pytest.importorskip("PIL.Image")
    frame = cv2.resize(cv2.imread(str(shared_data / "images" / "000000000139.jpg")), (320, 240))
    folder = tmp_path / "media"
    folder.mkdir()
    # Three different frames (an encoder merges identical ones into one).
    rgb = [image.fromarray(cv2.cvtColor(np.roll(frame, 40 * i, axis=1), cv2.COLOR_BGR2RGB)) for i in range(3)]
    rgb[0].save(folder / "clip.gif", save_all=True, append_images=rgb[1:], duration=200, loop=0)
    writer = cv2.VideoWriter(str(folder / "clip.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 5, (320, 240))
    for _ in range(2):
        writer.write(frame)
    writer.release()
    out = tmp_path / "run"
    proc = detect(folder, "--model", yolox_model, "--save", "--save-dir", out, "--quiet")
    assert proc.returncode == 0, proc.stderr
    frames = {p.name: int(cv2.VideoCapture(str(p)).get(cv2.CAP_PROP_FRAME_COUNT)) for p in out.glob("*.mp4")}
    assert frames == {"clip_gif.mp4": 3, "clip.mp4": 2}  # each named after its own source
