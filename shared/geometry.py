"""Boxes to 3D: camera intrinsics, robust box depth, back-projection, static extrinsics.

Pure numpy (OpenCV only for undistorting points). Conventions are ROS's:

* the optical frame (REP 103 ``*_optical_frame``): x right, y down, z forward, metres;
* a depth image holds z (distance along the optical axis), aligned pixel for pixel to the colour
  image; 0 and NaN mean "no reading";
* intrinsics as ``sensor_msgs/CameraInfo``: K from fx, fy, cx, cy and distortion ``D`` in
  OpenCV's order, ``plumb_bob`` (k1, k2, p1, p2, k3) or ``rational_polynomial``
  (k1, k2, p1, p2, k3, k4, k5, k6);
* a static transform as ``tf2 static_transform_publisher``: the pose of the child (optical)
  frame in the parent (base) frame, so ``p_base = R @ p_optical + t``, written in its positional
  order, ``x y z qx qy qz qw`` or ``x y z yaw pitch roll`` (``StaticTransform.parse``).

Every function takes all the detections of a frame at once (arrays of N rows).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

DISTORTION_MODELS = {"none": 0, "plumb_bob": 5, "rational_polynomial": 8}
"""Distortion models and how many coefficients each takes (fewer are padded with zeros)."""


@dataclass(frozen=True)
class Intrinsics:
    """A pinhole camera with lens distortion, as ``sensor_msgs/CameraInfo`` describes it."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion_model: str = "none"
    d: tuple[float, ...] = ()

    def __post_init__(self):
        if self.distortion_model not in DISTORTION_MODELS:
            raise ValueError(
                f"unknown distortion model {self.distortion_model!r} (known: {', '.join(DISTORTION_MODELS)})"
            )
        if len(self.d) > max(DISTORTION_MODELS[self.distortion_model], 0) and any(self.d):
            raise ValueError(
                f"{self.distortion_model} takes at most"
                f" {DISTORTION_MODELS[self.distortion_model]} coefficients, got {len(self.d)}"
            )
        if not (self.fx > 0 and self.fy > 0 and self.width > 0 and self.height > 0):
            raise ValueError("fx, fy, width and height must be > 0")
        problem = _implausible(self)
        if problem:
            raise ValueError(problem)

    @classmethod
    def of(cls, info) -> Intrinsics:
        """From anything with CameraInfo's field names (``shared.messages.CameraInfo``)."""
        return cls(
            int(info.width),
            int(info.height),
            float(info.fx),
            float(info.fy),
            float(info.cx),
            float(info.cy),
            info.distortion_model or "none",
            tuple(float(v) for v in info.d),
        )

    @property
    def matrix(self) -> np.ndarray:
        """K, 3x3 (read-only, built once: every frame's undistortion uses it)."""
        return self._arrays()[0]

    @property
    def coefficients(self) -> np.ndarray:
        """D padded to its model's length (empty for ``none`` or all zeros); read-only."""
        return self._arrays()[1]

    def _arrays(self) -> tuple[np.ndarray, np.ndarray]:
        cached = self.__dict__.get("_cached_arrays")
        if cached is None:
            k = np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])
            n = DISTORTION_MODELS[self.distortion_model]
            d = np.zeros(0) if n == 0 or not any(self.d) else np.array([*self.d, *[0.0] * (n - len(self.d))])
            k.setflags(write=False)
            d.setflags(write=False)
            cached = (k, d)
            object.__setattr__(self, "_cached_arrays", cached)  # frozen: a cache, not a field
        return cached

    def scaled(self, width: int, height: int) -> Intrinsics:
        """The same lens for an image resized to ``width`` x ``height``."""
        sx, sy = width / self.width, height / self.height
        return Intrinsics(
            width,
            height,
            self.fx * sx,
            self.fy * sy,
            (self.cx + 0.5) * sx - 0.5,
            (self.cy + 0.5) * sy - 0.5,
            self.distortion_model,
            self.d,
        )


MAX_SIDE_PX = 65535
"""The largest image side (as sensor_msgs/Image's uint32 allows more, no sensor has it)."""
FOCAL_RANGE = (0.01, 1000.0)
"""fx and fy, as multiples of the image's larger side: from about 178 degrees of view down to
0.06 degrees. A focal length outside it is not a lens but a forged or corrupt value (1e-320
made every position infinite)."""
MAX_DISTORTION = 1e4
"""The largest distortion coefficient magnitude taken (real lenses: well under 100)."""


def _implausible(intr: Intrinsics) -> str | None:
    """Why ``intr`` cannot be a real camera's, or None: every number finite, the focal lengths
    within FOCAL_RANGE of the image size, the principal point within an image's size of it,
    and the distortion coefficients bounded."""
    w, h = intr.width, intr.height
    if w > MAX_SIDE_PX or h > MAX_SIDE_PX:
        return f"image size {w}x{h} is over {MAX_SIDE_PX} pixels a side"
    numbers = (intr.fx, intr.fy, intr.cx, intr.cy, *intr.d)
    if not all(math.isfinite(v) for v in numbers):
        return "intrinsics must be finite numbers"
    side = max(w, h)
    lo, hi = FOCAL_RANGE[0] * side, FOCAL_RANGE[1] * side
    for name, f in (("fx", intr.fx), ("fy", intr.fy)):
        if not lo <= f <= hi:
            return f"{name} = {f:g} is not a focal length for a {w}x{h} image ({lo:g} to {hi:g} pixels)"
    if not (-w <= intr.cx <= 2 * w and -h <= intr.cy <= 2 * h):
        return f"principal point ({intr.cx:g}, {intr.cy:g}) is far outside the {w}x{h} image"
    if any(abs(v) > MAX_DISTORTION for v in intr.d):
        return f"distortion coefficients must be within +-{MAX_DISTORTION:g}"
    return None


_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-4)


def undistort(points_px: np.ndarray, intr: Intrinsics) -> np.ndarray:
    """Normalised image coordinates (x/z, y/z) of pixel positions, shape (N, 2), lens undone.

    Without distortion this is exact ((u - cx) / fx, ...); with it, OpenCV's iterative
    inversion, until a point reprojects within 1e-4 pixel or after 20 iterations (its default
    of 5 fixed iterations leaves up to a tenth of a pixel at the edges of a moderate lens; this
    leaves under 0.01 pixel at 96 degrees of view of a strong rational_polynomial lens, tested
    against cv2.projectPoints, at about a third of the cost of 20 fixed iterations)."""
    pts = np.asarray(points_px, np.float64).reshape(-1, 2)
    dist = intr.coefficients
    if dist.size == 0 or len(pts) == 0:
        return np.column_stack(((pts[:, 0] - intr.cx) / intr.fx, (pts[:, 1] - intr.cy) / intr.fy))
    out = cv2.undistortPoints(pts.reshape(-1, 1, 2), intr.matrix, dist, None, None, None, _UNDISTORT_CRITERIA)
    return out.reshape(-1, 2)


def box_depths(
    depth: np.ndarray,
    boxes: np.ndarray,
    *,
    scale_m: float = 1.0,
    central: float = 0.5,
    grid: int = 8,
    min_m: float = 0.1,
    max_m: float = 20.0,
    min_valid: int = 8,
) -> tuple[np.ndarray, np.ndarray]:
    """A robust depth (metres) and its confidence (0..1) for each box, shape (N,) each.

    The central ``central`` fraction of each box (by width and by height) is sampled on a
    ``grid`` x ``grid`` lattice of pixels; zeros, NaNs and readings outside ``[min_m, max_m]``
    are ignored and the median of the rest is the depth. ``scale_m`` turns raw values into
    metres (0.001 for ``16UC1`` millimetres). The confidence is the fraction of samples that are
    valid times the fraction of those within 5 % (at least 5 cm) of the median: high for a
    solid surface, low for holes or a box that straddles two distances. Fewer than
    ``min_valid`` valid samples: depth NaN, confidence 0. Cost is independent of box size."""
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    n = len(boxes)
    if n == 0:
        return np.zeros(0), np.zeros(0)
    h, w = depth.shape[:2]
    # At 20 boxes a frame the cost is the number of numpy calls, not the samples
    # (bench/depth.py): each step is one array operation for all boxes at once.
    lattice = (boxes @ _lattice_weights(grid, central)).astype(np.intp)  # (n, 2 * grid): xs, then ys
    np.minimum(np.maximum(lattice, 0, out=lattice), _lattice_bounds(grid, w, h), out=lattice)
    index = lattice[:, grid:, None] * w + lattice[:, None, :grid]  # (n, grid, grid) flat pixel index
    # Work in the image's own units (uint16 sorts fast); metres only at the end.
    raw = depth.reshape(-1)[index.reshape(n, -1)]  # a copy: sorted in place below
    sentinel: int | np.float32
    highest: float
    if raw.dtype.kind in "ui":
        sentinel = _int_max(raw.dtype)
        highest = math.floor(max_m / scale_m)
        valid = (raw >= max(1, math.ceil(min_m / scale_m))) & (raw <= highest)
    else:  # NaN compares False: invalid
        raw, sentinel = raw.astype(np.float32), np.float32(np.inf)
        highest = max_m / scale_m
        valid = (raw >= np.float32(min_m / scale_m)) & (raw <= np.float32(highest))
    count = valid.sum(axis=1)
    raw[~valid] = sentinel
    raw.sort(axis=1)  # the valid readings first, in order, then the sentinels
    samples = raw.shape[1]
    rows = np.arange(n)
    # The median of the first ``count``; rows with too few are masked by ``ok`` below.
    med_raw = (raw[rows, (count - 1) // 2].astype(np.float64) + raw[rows, count // 2]) * 0.5
    ok = count >= min_valid
    band = np.maximum(0.05 * med_raw, 0.05 / scale_m)[:, None]
    inside = (raw >= med_raw[:, None] - band) & (raw <= med_raw[:, None] + band)
    if highest * 1.05 + 0.05 / scale_m >= sentinel:  # a sentinel could fall in a band
        inside &= raw != sentinel
    med = np.where(ok, med_raw * scale_m, np.nan)
    conf = np.where(ok, inside.sum(axis=1) / samples, 0.0)
    return med, conf


_WEIGHTS: dict[tuple[int, float], np.ndarray] = {}
_BOUNDS: dict[tuple[int, int, int], np.ndarray] = {}
_INT_MAX: dict[np.dtype, int] = {}


def _lattice_weights(grid: int, central: float) -> np.ndarray:
    """(4, 2 * grid): ``boxes @`` it gives each box's lattice, x coordinates then y. A lattice
    point is ``x1 + (x2 - x1) * f`` with f the cell centres across the central fraction."""
    weights = _WEIGHTS.get((grid, central))
    if weights is None:
        f = 0.5 + ((np.arange(grid) + 0.5) / grid * 2 - 1) * (central / 2)
        weights = np.zeros((4, 2 * grid))
        weights[0, :grid], weights[2, :grid] = 1 - f, f  # x from x1, x2
        weights[1, grid:], weights[3, grid:] = 1 - f, f  # y from y1, y2
        _WEIGHTS[(grid, central)] = weights
    return weights


def _lattice_bounds(grid: int, w: int, h: int) -> np.ndarray:
    bounds = _BOUNDS.get((grid, w, h))
    if bounds is None:
        bounds = _BOUNDS[(grid, w, h)] = np.repeat([w - 1, h - 1], grid)
    return bounds


def _int_max(dtype: np.dtype) -> int:
    """The largest value of an integer dtype (np.iinfo, cached: it costs more than the sort)."""
    top = _INT_MAX.get(dtype)
    if top is None:
        top = _INT_MAX[dtype] = int(np.iinfo(dtype).max)
    return top


_CX, _CY = (0.5, 0.0, 0.5, 0.0), (0.0, 0.5, 0.0, 0.5)
_X1, _Y1, _X2, _Y2 = (1.0, 0.0, 0.0, 0.0), (0.0, 1.0, 0.0, 0.0), (0.0, 0.0, 1.0, 0.0), (0.0, 0.0, 0.0, 1.0)
_EDGE_POINTS = np.array([_CX, _CY, _X1, _CY, _X2, _CY, _CX, _Y1, _CX, _Y2]).T
"""``boxes @`` it: each box's centre and the midpoints of its left, right, top and bottom edges,
as x, y pairs (all linear in x1, y1, x2, y2)."""


def back_project(boxes: np.ndarray, z: np.ndarray, intr: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Box centres at depth ``z`` in the optical frame, (N, 3), and box sizes in metres, (N, 2).

    The centre, and the midpoints of the left, right, top and bottom edges, are undistorted;
    the width is the distance between the left and right midpoints at depth z, the height that
    between the top and bottom ones (a fronto-parallel object). NaN depth gives NaN rows."""
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    n = len(boxes)
    norm = undistort((boxes @ _EDGE_POINTS).reshape(-1, 2), intr).reshape(n, 5, 2)
    z = np.asarray(z, np.float64).reshape(n)
    centre = np.empty((n, 3))
    centre[:, :2] = norm[:, 0] * z[:, None]
    centre[:, 2] = z
    spans = norm[:, 2::2] - norm[:, 1::2]  # (n, 2, 2): right - left, bottom - top midpoints
    return centre, np.sqrt(np.einsum("ijk,ijk->ij", spans, spans)) * z[:, None]


def quaternion_from_rpy(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of roll about X, then pitch about Y, then yaw about Z, all about the fixed
    axes (URDF's ``rpy``, tf2's ``setRPY``): R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    )


def rotation_matrix(q) -> np.ndarray:
    """3x3 rotation of a quaternion (x, y, z, w); it is normalised first."""
    x, y, z, w = np.asarray(q, np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


TRANSFORM_FORMS = "'x y z qx qy qz qw' or 'x y z yaw pitch roll' (radians), as tf2 static_transform_publisher"
"""The two forms of a static transform, for help texts and messages."""
MAX_TRANSLATION_M = 1e6
"""The farthest a camera's optical frame is placed from its base frame (1000 km)."""


@dataclass(frozen=True)
class StaticTransform:
    """The pose of ``child_frame`` (the camera's optical frame) in ``parent_frame``.

    ``apply`` maps points from the child to the parent: ``p_parent = R @ p_child + t``."""

    translation: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    """Quaternion x, y, z, w (normalised on construction)."""
    parent_frame: str = "base_link"
    child_frame: str = "camera_optical_frame"
    _matrix: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        norm = math.sqrt(sum(v * v for v in self.rotation))
        if len(self.translation) != 3 or len(self.rotation) != 4 or not norm > 0:
            raise ValueError("a transform needs 3 translation values and a non-zero quaternion")
        if not all(math.isfinite(v) for v in (*self.translation, *self.rotation)):
            raise ValueError("a transform must be finite")
        if norm < 1e-6 or max(abs(v) for v in self.translation) > MAX_TRANSLATION_M:
            raise ValueError(
                f"a transform needs a quaternion of non-vanishing norm and a translation within {MAX_TRANSLATION_M:g} m"
            )
        object.__setattr__(self, "rotation", tuple(float(v) / norm for v in self.rotation))
        object.__setattr__(self, "translation", tuple(float(v) for v in self.translation))
        object.__setattr__(self, "_matrix", rotation_matrix(self.rotation))

    @classmethod
    def parse(
        cls, text: str, parent_frame: str = "base_link", child_frame: str = "camera_optical_frame"
    ) -> StaticTransform:
        """tf2's ``static_transform_publisher`` numbers, in its positional order:

        * ``"x y z qx qy qz qw"`` (7 numbers): translation and quaternion;
        * ``"x y z yaw pitch roll"`` (6, radians): yaw about Z, pitch about Y, roll about X,
          R = Rz(yaw) Ry(pitch) Rx(roll), as ``tf2::Quaternion::setRPY(roll, pitch, yaw)``.

        So ``ros2 run tf2_ros static_transform_publisher 0.1 0 1.2 -1.5708 0 -1.5708 base_link
        cam_optical_frame`` pastes as ``"0.1 0 1.2 -1.5708 0 -1.5708"``. Commas may separate the
        numbers too. ValueError names the problem."""
        try:
            values = [float(v) for v in text.replace(",", " ").split()]
        except ValueError:
            raise ValueError(f"bad transform {text!r}: expected numbers") from None
        if len(values) == 7:
            x, y, z, qx, qy, qz, qw = values
            return cls((x, y, z), (qx, qy, qz, qw), parent_frame, child_frame)
        if len(values) == 6:
            x, y, z, yaw, pitch, roll = values
            return cls((x, y, z), quaternion_from_rpy(roll, pitch, yaw), parent_frame, child_frame)
        raise ValueError(f"bad transform {text!r}: expected {TRANSFORM_FORMS}")

    @property
    def matrix(self) -> np.ndarray:
        """R, 3x3."""
        return self._matrix

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Points (N, 3) of the child frame in the parent frame."""
        return np.asarray(points, np.float64).reshape(-1, 3) @ self._matrix.T + np.asarray(self.translation)

    def as_list(self) -> list[float]:
        """[x, y, z, qx, qy, qz, qw]: how ``CameraInfo.base_from_optical`` carries it."""
        return [*self.translation, *self.rotation]


@dataclass(frozen=True)
class Localized:
    """3D for the N detections of a frame; rows without a usable depth are NaN and not ``valid``."""

    position_m: np.ndarray  # (N, 3), in ``frame``
    size_m: np.ndarray  # (N, 2): width, height
    confidence: np.ndarray  # (N,)
    valid: np.ndarray  # (N,) bool
    frame: str


def localize(
    boxes: np.ndarray,
    depth: np.ndarray,
    intr: Intrinsics,
    *,
    scale_m: float = 1.0,
    transform: StaticTransform | None = None,
    optical_frame: str = "camera_optical_frame",
    **depth_options,
) -> Localized:
    """Every box of a frame to a 3D position and metric size, in the base frame of ``transform``
    (or the optical frame without one). ``depth`` must be aligned to the image ``intr``
    describes; ``depth_options`` go to ``box_depths``. ``valid`` rows are finite throughout;
    ValueError for a depth scale that is not finite and positive."""
    if not (math.isfinite(scale_m) and 0 < scale_m <= 1000):
        raise ValueError(f"depth scale {scale_m!r} m per unit is not physically possible")
    z, conf = box_depths(depth, boxes, scale_m=scale_m, **depth_options)
    centre, size = back_project(boxes, z, intr)
    frame = optical_frame
    if transform is not None:
        centre, frame = transform.apply(centre), transform.parent_frame
    # Never a non-finite position or size: a row that is not finite throughout is not valid
    # (a sum is finite only when every term is).
    valid = np.isfinite(centre.sum(axis=1) + size.sum(axis=1))
    return Localized(centre, size, conf, valid, frame)
