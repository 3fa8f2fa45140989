"""`visionmesh detect` through real subprocesses (the `visionmesh` command, and `python -m`)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from services.detector.model import load_model

REPO = Path(__file__).resolve().parents[2]
RUNNERS = {
    "visionmesh": [sys.executable, "-m", "services", "detect"],
    "module": [sys.executable, "-m", "services.detector.detect_cli"],
}


def detect(*args, runner: str = "visionmesh") -> subprocess.CompletedProcess:
    return subprocess.run([*RUNNERS[runner], *map(str, args)], cwd=REPO, capture_output=True, text=True, timeout=300)


def _lines(text: str) -> list[dict]:
    return [json.loads(line) for line in text.splitlines() if line.strip()]


def _assert_usage_error(proc: subprocess.CompletedProcess, fragment: str) -> None:
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("visionmesh detect: error: ") and fragment in lines[0], lines[0]
    assert proc.stdout == ""


@pytest.fixture(scope="module")
def images(shared_data) -> Path:
    return shared_data / "images"


@pytest.mark.parametrize("runner", sorted(RUNNERS))
def test_folder_and_file_to_stdout(runner, images, yolox_model):
    one = images / "000000000139.jpg"
    proc = detect(images, one, "--model", yolox_model, runner=runner)
    assert proc.returncode == 0, proc.stderr
    records = _lines(proc.stdout)
    assert [r["image"] for r in records] == [str(p) for p in sorted(images.glob("*.jpg"))] + [str(one)]
    # Exactly what the library returns, rounded as to_list() rounds.
    det = load_model(yolox_model)
    for r in records:
        img = cv2.imread(r["image"])
        assert (r["width"], r["height"]) == (img.shape[1], img.shape[0])
        assert r["detections"] == det.detect(img).to_list()
        assert "frame" not in r
    first = records[0]["detections"][0]
    assert set(first) == {"class_id", "label", "score", "box"} and first["label"] == "tv"


def test_options_and_json_out(tmp_path, images, yolox_model):
    out = tmp_path / "dets.jsonl"
    proc = detect(
        images,
        "--model",
        yolox_model,
        "--classes",
        "person, tv",
        "--max-det",
        "2",
        "--score",
        "0.5",
        "--iou",
        "0.5",
        "--per-class-nms",
        "--threads",
        "1",
        "--providers",
        "CPUExecutionProvider",
        "--json-out",
        out,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == ""
    records = _lines(out.read_text())
    assert len(records) == 20
    dets = [d for r in records for d in r["detections"]]
    assert dets and {d["label"] for d in dets} <= {"person", "tv"}
    assert all(len(r["detections"]) <= 2 for r in records)
    assert all(d["score"] >= 0.5 for d in dets)
    assert {d["label"] for d in _lines(out.read_text())[0]["detections"]} == {"tv", "person"}


def test_save_annotated_images(tmp_path, images, yolox_model):
    src = images / "000000002587.jpg"
    proc = detect(src, "--model", yolox_model, "--save-annotated", tmp_path / "ann")
    assert proc.returncode == 0, proc.stderr
    drawn = cv2.imread(str(tmp_path / "ann" / src.name))
    original = cv2.imread(str(src))
    assert drawn is not None and drawn.shape == original.shape
    assert np.abs(drawn.astype(int) - original).max() > 100  # boxes were drawn


def test_video_frames(tmp_path, images, yolox_model):
    video = tmp_path / "clip.mp4"
    frames = [
        cv2.resize(cv2.imread(str(images / n)), (320, 240))
        for n in ("000000000139.jpg", "000000006894.jpg", "000000001675.jpg")
    ]
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 5, (320, 240))
    assert writer.isOpened()
    for f in frames:
        writer.write(f)
    writer.release()
    proc = detect(video, "--model", yolox_model, "--save-annotated", tmp_path / "ann", runner="module")
    assert proc.returncode == 0, proc.stderr
    records = _lines(proc.stdout)
    assert [r["frame"] for r in records] == [1, 2, 3]
    assert all(r["image"] == str(video) and (r["width"], r["height"]) == (320, 240) for r in records)
    assert "elephant" in {d["label"] for d in records[1]["detections"]}
    assert "cat" in {d["label"] for d in records[2]["detections"]}
    assert sorted(p.name for p in (tmp_path / "ann").iterdir()) == [
        "clip_1.jpg",
        "clip_2.jpg",
        "clip_3.jpg",
    ]


def test_error_missing_source(yolox_model, tmp_path):
    _assert_usage_error(
        detect(tmp_path / "missing.jpg", "--model", yolox_model), f"source not found: {tmp_path / 'missing.jpg'}"
    )


def test_error_unreadable_image(yolox_model, tmp_path):
    bad = tmp_path / "broken.jpg"
    bad.write_text("not a jpeg")
    _assert_usage_error(detect(bad, "--model", yolox_model), f"cannot read image: {bad}")


def test_error_bad_model(images, tmp_path):
    fake = tmp_path / "fake.onnx"
    fake.write_text("hello")
    _assert_usage_error(detect(images, "--model", fake), f"not an ONNX model: {fake}")
    _assert_usage_error(detect(images, "--model", tmp_path / "none.onnx", runner="module"), "model not found:")


def test_error_unknown_class(images, yolox_model):
    _assert_usage_error(
        detect(images, "--model", yolox_model, "--classes", "person,unicorn"),
        "unknown class name 'unicorn' (known: person, bicycle,",
    )


def test_error_unavailable_provider(images, yolox_model):
    _assert_usage_error(
        detect(images, "--model", yolox_model, "--providers", "NoSuchProvider"),
        "execution provider not available: NoSuchProvider",
    )


def test_error_bad_flag_value(images, yolox_model):
    proc = detect(images, "--model", yolox_model, "--score", "2")
    assert proc.returncode == 2 and "visionmesh detect: error:" in proc.stderr
    assert "Traceback" not in proc.stderr
