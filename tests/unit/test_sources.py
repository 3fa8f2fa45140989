import numpy as np
import pytest

from services.sources.source import EndOfStream, FolderSource, SyntheticSource, backoff_delays, open_source
from shared.settings import UsageError


def test_synthetic_is_deterministic_and_moves():
    a, b = SyntheticSource(320, 240), SyntheticSource(320, 240)
    frames_a = [a.read() for _ in range(3)]
    frames_b = [b.read() for _ in range(3)]
    assert all(np.array_equal(x, y) for x, y in zip(frames_a, frames_b))
    assert frames_a[0].shape == (240, 320, 3)
    assert not np.array_equal(frames_a[0], frames_a[1])
    assert open_source("synthetic:64x48").read().shape == (48, 64, 3)


def test_video_file(shared_data):
    src = open_source(str(shared_data / "videos" / "one-by-one-person-detection.mp4"))
    assert src.info.kind == "file" and src.info.frame_count == 1394 and src.info.fps == pytest.approx(10, abs=0.1)
    assert src.read().shape == (432, 768, 3)
    src.seek(1393)
    src.read()
    with pytest.raises(EndOfStream):
        src.read()


def test_image_folder_sorted(shared_data):
    src = open_source(str(shared_data / "images"))
    assert isinstance(src, FolderSource) and src.info.frame_count == 20
    assert src.files == sorted(src.files)
    first = src.read()
    assert first.shape == (426, 640, 3)  # 000000000139.jpg


@pytest.mark.parametrize(
    "spec, message",
    [
        ("/nonexistent/video.mp4", "source not found"),
        ("synthetic:axb", "bad synthetic size"),
    ],
)
def test_bad_sources(spec, message):
    with pytest.raises(UsageError, match=message):
        open_source(spec)


def test_empty_and_not_a_video(tmp_path):
    with pytest.raises(UsageError, match="has no images"):
        open_source(str(tmp_path))
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"this is not a video" * 100)
    with pytest.raises(UsageError, match="cannot open video"):
        open_source(str(junk))


def test_backoff_doubles_to_a_cap():
    delays = backoff_delays(0.5, 4)
    assert [next(delays) for _ in range(6)] == [0.5, 1, 2, 4, 4, 4]


def test_a_looping_file_starts_again(tmp_path):
    import cv2

    path = tmp_path / "five.mp4"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10, (64, 48))
    for i in range(5):
        writer.write(np.full((48, 64, 3), i * 40, np.uint8))
    writer.release()
    src = open_source(str(path))
    first = [src.read() for _ in range(5)]
    with pytest.raises(EndOfStream):
        src.read()
    src.seek(0)
    again = [src.read() for _ in range(5)]
    assert all(abs(int(a.mean()) - int(b.mean())) <= 2 for a, b in zip(first, again))
