"""Generated ROS 2 CDR inputs for the ros2: source's validation boundary, each with the reason it
must be refused for (None: a valid image), known by construction.

``malformed()``: bytes that are not CDR of a sensor_msgs/Image (cut short, a wrong
encapsulation, trailing junk, an array length past the end). ``extreme()``: well-formed CDR
whose values are at or past the edges (sizes of 0 and 2^32-1, steps that do not fit, unknown and
absurdly long encodings, stamps that are not times) and small valid images at the edges.
"""

from __future__ import annotations

import struct

import numpy as np

from tests.ros2.stand_in import TS, image_payload

U32 = 2**32 - 1


def tiny(w: int = 4, h: int = 4) -> np.ndarray:
    return (np.arange(w * h * 3, dtype=np.uint32) % 251).astype(np.uint8).reshape(h, w, 3)


def _time(sec: int, nanosec: int):
    T = TS.types
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id="c")


def malformed(count: int = 15) -> list[tuple[str, bytes, str]]:
    """``count`` undecodable payloads (the issue's 15): cut at every few bytes, then the others."""
    good = image_payload(tiny())
    data_len_at = len(good) - 48 - 4  # the uint32 length of ``data`` (48 bytes) right before it
    others = [
        ("empty", b"", "undecodable"),
        ("big-endian marker, no body", b"\x00\x01\x00\x00", "undecodable"),
        ("unknown encapsulation", b"\x00\x07" + good[2:], "undecodable"),
        ("trailing junk", good + b"\xff" * 64, "undecodable"),
        (
            "data length past the end",
            good[:data_len_at] + struct.pack("<I", U32) + good[data_len_at + 4 :],
            "undecodable",
        ),
    ]
    cuts = [(f"cut at {n}", good[:n], "undecodable") for n in range(6, len(good) - 8, max(1, len(good) // 12))]
    return (others + cuts)[:count]


def extreme() -> list[tuple[str, bytes, str | None]]:
    img = tiny()
    row = img.reshape(-1)
    return [
        ("width 2^32-1", image_payload(img, width=U32), "too_large"),
        ("height 2^32-1", image_payload(img, height=U32), "too_large"),
        ("both 2^32-1, step 2^32-1", image_payload(img, width=U32, height=U32, step=U32), "too_large"),
        (
            "4096x4097: one row over the pixel limit",
            image_payload(img, width=4096, height=4097, step=4096 * 3),
            "too_large",
        ),
        ("width 0", image_payload(img, width=0), "size"),
        ("height 0", image_payload(img, height=0), "size"),
        ("step 0", image_payload(img, step=0), "size"),
        ("step 2^32-1", image_payload(img, step=U32), "size"),
        ("data one byte short", image_payload(img, data=row[:-1]), "size"),
        ("no data", image_payload(img, data=np.zeros(0, np.uint8)), "size"),
        ("encoding empty", image_payload(img, encoding=""), "encoding"),
        ("encoding 10000 chars", image_payload(img, encoding="x" * 10000), "encoding"),
        ("encoding bayer_rggb8", image_payload(img, encoding="bayer_rggb8"), "encoding"),
        ("encoding 32FC1 on a colour topic", image_payload(img, encoding="32FC1"), "encoding"),
        ("encoding with a NUL", image_payload(img, encoding="bgr8\x00"), "encoding"),
        ("stamp sec -2^31", image_payload(img, header=_time(-(2**31), 0)), "stamp"),
        ("stamp nanosec 2^32-1", image_payload(img, header=_time(0, U32)), "stamp"),
        ("1x1 bgr8", image_payload(tiny(1, 1)), None),
        ("16384x1 bgr8", image_payload(tiny(16384, 1)), None),
        ("padded rows (step 4096)", image_payload(img, step=4096, data=np.zeros(4096 * 3 + 12, np.uint8)), None),
        (
            "is_bigendian 255 mono16",
            image_payload(img, encoding="mono16", is_bigendian=255, step=8, data=row[:32]),
            None,
        ),
        ("stamp 0 (unstamped)", image_payload(img, header=_time(0, 0)), None),
    ]
