"""RGB-D sources: a TUM RGB-D folder and a synthetic scene, each with depth and intrinsics.

An ``RGBDSource`` is a ``Source`` whose ``read()`` returns the colour image as every source does
and also sets, for that image:

* ``depth``: the aligned depth image (uint16 millimetres, ``16UC1``), or None where it has none;
* ``camera_info``: its intrinsics (``shared.geometry.Intrinsics``);
* ``transform``: its static extrinsics (``StaticTransform``), or None where it knows none.

``tum:DIR`` (or a folder with ``rgb/`` and ``depth/`` in it) is the TUM RGB-D benchmark layout:
16-bit PNGs named by their timestamps (``1305031102.175304.png``), depth in units of 1/5000 m
unless ``DIR/camera_info.json`` says ``"depth_scale"``; each colour image takes the depth image
of the nearest timestamp within 20 ms (as TUM's associate.py), else none. ``synthetic-rgbd[:WxH]``
renders drawn figures at known positions; ``synthetic-rgbd:SCENE.json`` a scene described in a
file (``load_scene``), e.g. person crops seen by two cameras.
"""

from __future__ import annotations

import json
from decimal import Decimal
from pathlib import Path

import cv2
import numpy as np

from services.sources.base import EndOfStream, Source, SourceError, SourceInfo
from services.sources.physical import checked_intrinsics
from services.sources.rejects import Rejected
from services.sources.synthetic_rgbd import Figure, Scene, drawn_figure
from shared.clock import HOST_CLOCK, host_clock
from shared.depth_pairing import DepthPairer
from shared.geometry import Intrinsics, StaticTransform
from shared.settings import UsageError

TUM_DEPTH_SCALE = 5000.0
TUM_INTRINSICS = {"fx": 525.0, "fy": 525.0, "cx": 319.5, "cy": 239.5, "width": 640, "height": 480}
"""TUM's documented 'ROS default' intrinsics, for sequences whose own are not given."""
TUM_MAX_DIFFERENCE_NS = 20_000_000


class RGBDSource(Source):
    depth: np.ndarray | None = None
    camera_info: Intrinsics
    transform: StaticTransform | None = None


def is_tum_folder(path: Path) -> bool:
    try:
        return (path / "rgb").is_dir() and (path / "depth").is_dir()
    except OSError:  # an unreadable folder: open_source says so in its own words
        return False


def stamp_of(seconds: str) -> int:
    """ns since the epoch of a TUM timestamp (``1305031102.175304``), exactly (no float
    rounding: a double holds 16 digits, a TUM stamp in ns 19); ValueError if it is none."""
    try:
        ns = Decimal(seconds.strip()).scaleb(9)
        if not ns.is_finite() or ns < 0:
            raise ValueError
        return int(ns.to_integral_value())
    except (ArithmeticError, ValueError):
        raise ValueError(f"not a timestamp: {seconds[:40]!r}") from None


def _stamped(folder: Path, suffixes=(".png",)) -> list[tuple[int, Path]]:
    """(stamp in ns, path) of the images of ``folder``, in time order: from ``<folder>.txt`` when
    there is one (TUM's ``rgb.txt``/``depth.txt``: ``timestamp filename`` lines, ``#`` comments),
    else (or when it lists nothing) from the file names (the timestamp in seconds)."""
    listing = folder.with_name(folder.name + ".txt")
    listed = _listed(listing) if listing.is_file() else []
    if listed:
        return sorted(listed)
    out = []
    for p in folder.iterdir():
        if p.suffix.lower() not in suffixes:
            continue
        try:
            out.append((stamp_of(p.stem), p))
        except ValueError:
            continue
    return sorted(out)


def _listed(listing: Path) -> list[tuple[int, Path]]:
    out = []
    for number, line in enumerate(listing.read_text(errors="replace").splitlines(), 1):
        fields = line.split()
        if not fields or fields[0].startswith("#"):
            continue
        try:
            if len(fields) < 2:
                raise ValueError("expected 'timestamp filename'")
            out.append((stamp_of(fields[0]), listing.parent / fields[1]))
        except ValueError as exc:
            raise UsageError(f"{listing}:{number}: {exc}") from None
    return out


MAX_DEPTH_SCALE = 1e6
"""Depth units per metre at most (a micrometre); TUM's 5000, millimetres 1000."""


def _calibration(path: Path) -> dict:
    """A TUM folder's ``camera_info.json`` (intrinsics, ``depth_scale``), checked: one line
    naming what is wrong, never a traceback or a depth of inf."""
    if not path.exists():
        return {}
    try:
        meta = json.loads(path.read_text())
        if not isinstance(meta, dict):
            raise ValueError("expected a JSON object")
        if "depth_scale" in meta:
            scale = float(meta["depth_scale"])
            if not 0 < scale <= MAX_DEPTH_SCALE:  # NaN fails too
                raise ValueError(f"depth_scale {scale:g} must be > 0 and at most {MAX_DEPTH_SCALE:g} units per metre")
            meta["depth_scale"] = scale
    except (OSError, ValueError, TypeError) as exc:  # JSONDecodeError is a ValueError
        raise UsageError(f"invalid {path}: {exc}") from None
    return meta


class TumSource(RGBDSource):
    """A TUM RGB-D folder: ``rgb/`` and ``depth/`` PNGs named by timestamp (or listed with
    their timestamps in ``rgb.txt`` and ``depth.txt``). Each image's ``stamp_ns`` is its own
    timestamp: folders recorded together replay on one clock, whenever each camera starts."""

    clock = "source: tum timestamps"

    def __init__(self, folder: Path, fps: float | None = None):
        meta = _calibration(folder / "camera_info.json")
        self.scale = meta.pop("depth_scale", TUM_DEPTH_SCALE)
        self.rgb = _stamped(folder / "rgb", (".png", ".jpg", ".jpeg"))
        if not self.rgb:
            raise UsageError(f"TUM folder {folder} has no timestamp-named images in rgb/")
        depth = _stamped(folder / "depth")
        pairer = DepthPairer(tolerance_ns=TUM_MAX_DIFFERENCE_NS, keep=max(1, len(depth)))
        for stamp, path in depth:
            pairer.add(stamp, path)  # sizes are checked when read; here only the time association
        self.depth_paths = [pairer.pair(stamp, 0, 0).depth for stamp, _ in self.rgb]
        self.misses = dict(pairer.misses)
        first = cv2.imread(str(self.rgb[0][1]), cv2.IMREAD_COLOR)
        if first is None:
            raise UsageError(f"cannot decode image {self.rgb[0][1]}")
        h, w = first.shape[:2]
        self.camera_info = intrinsics_from(meta, w, h, TUM_INTRINSICS)
        try:
            checked_intrinsics(self.camera_info, "settings")
        except Rejected as exc:
            raise UsageError(f"{folder / 'camera_info.json'}: {exc.detail}") from None
        self.transform = None
        if len(self.rgb) > 1:
            span = (self.rgb[-1][0] - self.rgb[0][0]) / 1e9
            fps = fps or ((len(self.rgb) - 1) / span if span > 0 else 30.0)
        self.info = SourceInfo("folder", fps or 30.0, len(self.rgb))
        self.position = 0
        self.stamp_ns: int | None = None

    def seek(self, frame: int) -> None:
        self.position = frame

    def read(self) -> np.ndarray:
        if self.position >= len(self.rgb):
            raise EndOfStream
        i = self.position
        self.position += 1
        self.stamp_ns = self.rgb[i][0]
        img = cv2.imread(str(self.rgb[i][1]), cv2.IMREAD_COLOR)
        if img is None:
            raise SourceError(f"cannot decode image {self.rgb[i][1]}")
        self.depth = None
        path = self.depth_paths[i]
        if path is not None:
            raw = cv2.imread(str(path), cv2.IMREAD_ANYDEPTH)
            if raw is None or raw.dtype != np.uint16:
                raise SourceError(f"{path}: not a 16-bit depth PNG")
            self.depth = (
                raw
                if self.scale == 1000.0
                else np.clip(np.round(raw * (1000.0 / self.scale)), 0, 65535).astype(np.uint16)
            )
        return img


class SyntheticRGBDSource(RGBDSource):
    """A rendered scene: its ground truth is ``scene`` (see synthetic_rgbd.py). Scene time is the
    host clock (shared/clock.py), and so is each image's stamp (``stamp_ns``): cameras that
    render the same scene from different poses see the figures where they are at the same
    moment, on one mapping for every camera of the host."""

    clock = HOST_CLOCK

    def __init__(self, scene: Scene, fps: float = 10.0, frames: int | None = None):
        self.scene = scene
        self.camera_info = scene.intrinsics
        self.transform = scene.pose
        self.fps = fps
        self.index = 0
        self.info = SourceInfo("synthetic", fps, frames)
        self.truth: list = []
        """What the last image shows: each figure's ground truth (synthetic_rgbd.Scene.render)."""
        self.stamp_ns = 0

    def seek(self, frame: int) -> None:
        self.index = frame

    def read(self) -> np.ndarray:
        if self.info.frame_count is not None and self.index >= self.info.frame_count:
            raise EndOfStream
        self.stamp_ns = host_clock().now_ns()
        img, self.depth, self.truth = self.scene.render(self.stamp_ns / 1e9, self.index)
        self.index += 1
        return img


def intrinsics_from(table: dict, width: int, height: int, default: dict | None = None) -> Intrinsics:
    """Intrinsics from a CameraInfo-like table (fx, fy, cx, cy, distortion_model, d, and the
    width/height they were calibrated at, scaled to ``width`` x ``height``)."""
    values = {**(default or {}), **table}
    try:
        d = tuple(float(v) for v in values.get("d", ()))
        model = values.get("distortion_model") or {0: "none", 5: "plumb_bob", 8: "rational_polynomial"}.get(
            len(d), "plumb_bob"
        )
        intr = Intrinsics(
            int(values.get("width", width)),
            int(values.get("height", height)),
            float(values["fx"]),
            float(values["fy"]),
            float(values["cx"]),
            float(values["cy"]),
            model,
            d,
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise UsageError(f"invalid camera info {table!r}: {exc}") from None
    return intr if (intr.width, intr.height) == (width, height) else intr.scaled(width, height)


def default_scene(width: int = 640, height: int = 480) -> Scene:
    """Three drawn figures 3-5 m in front of an undistorted camera, walking to and fro."""
    intr = Intrinsics(width, height, 0.9 * width, 0.9 * width, width / 2 - 0.5, height / 2 - 0.5)
    figures = [
        Figure(drawn_figure(i), (x, 0.3, z), 1.7, (0.6, 0.0, 0.2), period)
        for i, (x, z, period) in enumerate([(-1.2, 4.0, 9.0), (0.2, 3.0, 13.0), (1.3, 5.0, 7.0)])
    ]
    return Scene(figures, intr, StaticTransform(child_frame="camera_optical_frame"))


def load_scene(path: Path) -> Scene:
    """A scene from JSON: ``camera`` (CameraInfo-like table with width and height),
    ``extrinsics`` ("x y z qx qy qz qw" or "x y z yaw pitch roll", tf2's order), ``base_frame``,
    ``optical_frame``, ``figures`` (``image`` path, optional ``crop`` [x1, y1, x2, y2],
    ``position``, ``height_m``, ``swing``, ``period_s``), and ``noise``, ``holes``, ``seed``."""
    try:
        spec = json.loads(path.read_text())
        cam = spec["camera"]
        intr = intrinsics_from(cam, int(cam["width"]), int(cam["height"]))
        pose = StaticTransform.parse(
            spec.get("extrinsics", "0 0 0 0 0 0 1"),
            spec.get("base_frame", "base_link"),
            spec.get("optical_frame", "camera_optical_frame"),
        )
        figures: list[Figure] = []
        for f in spec["figures"]:
            img = cv2.imread(str(f["image"]), cv2.IMREAD_COLOR) if "image" in f else drawn_figure(len(figures))
            if img is None:
                raise ValueError(f"cannot read {f['image']}")
            if "crop" in f:
                x1, y1, x2, y2 = (int(v) for v in f["crop"])
                img = img[y1:y2, x1:x2].copy()
            figures.append(
                Figure(
                    img,
                    tuple(f["position"]),
                    float(f.get("height_m", 1.7)),
                    tuple(f.get("swing", (0, 0, 0))),
                    float(f.get("period_s", 10.0)),
                )
            )
        return Scene(
            figures,
            intr,
            pose,
            float(spec.get("wall_m", 8.0)),
            float(spec.get("noise", 0.005)),
            float(spec.get("holes", 0.03)),
            int(spec.get("seed", 0)),
        )
    except (OSError, KeyError, TypeError, ValueError) as exc:
        raise UsageError(f"invalid scene {path}: {exc}") from None


def open_rgbd_source(spec: str) -> RGBDSource | None:
    """The RGB-D source ``spec`` names, or None if it names none (another kind of source)."""
    if spec == "synthetic-rgbd" or spec.startswith("synthetic-rgbd:"):
        arg = spec.partition(":")[2]
        if arg.lower().endswith(".json"):
            return SyntheticRGBDSource(load_scene(Path(arg).expanduser()))
        try:
            w, h = (int(v) for v in (arg or "640x480").lower().split("x"))
        except ValueError:
            raise UsageError(f"bad synthetic-rgbd size {arg!r}: expected WxH or SCENE.json") from None
        return SyntheticRGBDSource(default_scene(w, h))
    folder = Path(spec.removeprefix("tum:")).expanduser()
    if spec.startswith("tum:") or (folder.is_dir() and is_tum_folder(folder)):
        if not is_tum_folder(folder):
            raise UsageError(f"TUM folder {folder} needs rgb/ and depth/ folders")
        return TumSource(folder)
    return None
