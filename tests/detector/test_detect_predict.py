"""`visionmesh detect` in the habits of `yolo predict`: default model, folders of images and
videos, image URLs and streams, the per-image line, --save (mp4), --save-txt, --vid-stride, --imgsz."""

from __future__ import annotations

import functools
import http.server
import json
import re
import shutil
import threading
from collections import Counter

import cv2
import pytest

from .test_detect_cli import detect

LINE = re.compile(
    r"^(image|video) (\d+)/(\d+)(?: \(frame (\d+)/(\d+)\))? (.+): "
    r"(\d+)x(\d+) (.+), (\d+\.\d)ms$"
)


@pytest.fixture(scope="module")
def images(shared_data):
    return shared_data / "images"


@pytest.fixture
def media(tmp_path, images):
    folder = tmp_path / "media"
    folder.mkdir()
    shutil.copy(images / "000000000139.jpg", folder / "a.jpg")
    writer = cv2.VideoWriter(str(folder / "b.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 5, (320, 240))
    for name in ("000000000139.jpg", "000000006894.jpg", "000000001675.jpg", "000000000139.jpg"):
        writer.write(cv2.resize(cv2.imread(str(images / name)), (320, 240)))
    writer.release()
    return folder


def expected_counts(dets: list[dict]) -> str:
    counts = Counter(d["label"] for d in dets)
    return ", ".join(f"{n} {k}{'s' if n > 1 else ''}" for k, n in counts.items()) or "(no detections)"


def test_folder_of_images_and_videos_with_default_model(media, shared_data, tmp_path):
    out = tmp_path / "run"
    proc = detect(media, "--assets", shared_data, "--save", "--save-txt", "--save-dir", out, "--vid-stride", "2")
    assert proc.returncode == 0, proc.stderr
    records = [json.loads(line) for line in proc.stdout.splitlines()]
    assert [(r["image"].rsplit("/", 1)[-1], r.get("frame")) for r in records] == [
        ("a.jpg", None),
        ("b.mp4", 1),
        ("b.mp4", 3),
    ]
    lines = [LINE.match(line) for line in proc.stderr.splitlines() if line.startswith(("image", "video"))]
    assert all(lines) and len(lines) == 3, proc.stderr
    for match, record in zip(lines, records):
        assert match.group(6) == record["image"] and match.group(3) == "2"
        assert (int(match.group(7)), int(match.group(8))) == (record["width"], record["height"])
        assert match.group(9) == expected_counts(record["detections"])
    assert lines[1].group(4, 5) == ("1", "4") and lines[2].group(4) == "3"  # the JSON's frame numbers
    speed = r"^Speed: (\d+\.\dms \w+, ){2}\d+\.\dms postprocess per image at shape \(1, 3, 416, 416\)$"
    assert re.match(speed, proc.stderr.splitlines()[-2]), proc.stderr  # Ultralytics' closing line
    # --save: the image annotated, the video as an mp4 of the frames detected.
    assert cv2.imread(str(out / "a.jpg")).shape == cv2.imread(str(media / "a.jpg")).shape
    video = cv2.VideoCapture(str(out / "b.mp4"))
    assert int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == 2 and video.read()[1].shape == (240, 320, 3)
    # --save-txt: YOLO lines, normalised, for each image and frame with detections.
    first = records[0]
    label_lines = (out / "labels" / "a.txt").read_text().splitlines()
    assert len(label_lines) == len(first["detections"]) > 0
    cls, cx, cy, w, h = label_lines[0].split()
    x1, y1, x2, y2 = first["detections"][0]["box"]
    assert int(cls) == first["detections"][0]["class_id"]
    assert abs(float(cx) - (x1 + x2) / 2 / first["width"]) < 1e-3
    assert abs(float(cy) - (y1 + y2) / 2 / first["height"]) < 1e-3
    assert abs(float(w) - (x2 - x1) / first["width"]) < 1e-3
    assert abs(float(h) - (y2 - y1) / first["height"]) < 1e-3
    # Frames count from 1 in label names as in the JSON and on stderr (stride 2: frames 1 and 3).
    assert (out / "labels" / "b_1.txt").exists() and not (out / "labels" / "b_2.txt").exists()


def test_image_url_and_video_stream_over_http(media, shared_data, tmp_path):
    served = tmp_path / "served"
    served.mkdir()
    shutil.copy(media / "a.jpg", served / "a.jpg")
    # MJPEG in AVI reads front to back: a plain HTTP server without ranges can stream it.
    writer = cv2.VideoWriter(str(served / "c.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 5, (320, 240))
    for _ in range(4):
        writer.write(cv2.resize(cv2.imread(str(media / "a.jpg")), (320, 240)))
    writer.release()
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(served))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        base = f"http://127.0.0.1:{server.server_address[1]}"
        proc = detect(f"{base}/a.jpg", f"{base}/c.avi", "--assets", shared_data, "--quiet")
    finally:
        server.shutdown()
        server.server_close()
    assert proc.returncode == 0, proc.stderr
    records = [json.loads(line) for line in proc.stdout.splitlines()]
    assert records[0]["image"].endswith("/a.jpg") and records[0]["detections"]
    assert [r.get("frame") for r in records[1:]] == [1, 2, 3, 4]
    assert proc.stderr == ""  # --quiet


def test_imgsz_of_a_fixed_model_and_family_defaults(images, shared_data):
    proc = detect(images / "000000000139.jpg", "--assets", shared_data, "--imgsz", "640")
    assert proc.returncode == 2
    assert "takes a fixed 416x416 input; --imgsz 640 cannot change it" in proc.stderr
    same = detect(images / "000000000139.jpg", "--assets", shared_data, "--imgsz", "416", "--quiet")
    assert same.returncode == 0, same.stderr
    scores = [d["score"] for d in json.loads(same.stdout)["detections"]]
    assert scores and min(scores) >= 0.3  # YOLOX: the demo's 0.3
