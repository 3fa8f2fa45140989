"""Decoding raw detector outputs into boxes, then NMS. Pure numpy + cv2.dnn NMS.

Layouts (batch 1):

* YOLOX ``[1, N, 5+C]``: per grid cell ``tx, ty, tw, th, obj, p_1..p_C`` (obj and p already
  sigmoided), ``N`` = cells of strides 8/16/32; ``cx = (tx+gx)*s``, ``w = exp(tw)*s``,
  score = obj * p. An export made with ``--decode_in_inference`` (family ``yolox_decoded``) has
  the same shape but ``cx, cy, w, h`` already in input pixels: ``looks_decoded`` tells them apart.
* Ultralytics v8/v11 ``[1, 4+C, N]``: ``cx, cy, w, h`` in input pixels then C class scores,
  no objectness.
* End-to-end ``[1, K, 6]``: ``x1, y1, x2, y2, score, class``, NMS already done in the graph.

Each box keeps only its best class (as Ultralytics with ``multi_label=False`` and YOLOX's
class-agnostic demo); the class filter applies to that best class. Scores pass when
``score >= threshold``. Boxes stay in model-input pixels; see ``letterbox.boxes_to_source``.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

STRIDES = (8, 16, 32)
FAMILIES = ("yolox", "yolox_decoded", "ultralytics", "end2end")


@dataclass(frozen=True, slots=True)
class Candidates:
    """Detections before they are mapped to the source image: boxes in the model's input."""

    boxes: np.ndarray  # (N, 4) float32 x1, y1, x2, y2
    scores: np.ndarray  # (N,) float32
    class_ids: np.ndarray  # (N,) int64

    def __len__(self) -> int:
        return len(self.scores)

    def take(self, idx: np.ndarray) -> Candidates:
        """The candidates at ``idx`` (indices or a boolean mask), in that order."""
        return Candidates(self.boxes[idx], self.scores[idx], self.class_ids[idx])


def num_anchors(input_w: int, input_h: int, strides: Iterable[int] = STRIDES) -> int:
    """Anchor points of a YOLOX-style head on an ``input_w`` x ``input_h`` input: one per cell of
    each stride's grid."""
    return sum((input_w // s) * (input_h // s) for s in strides)


@lru_cache(maxsize=8)
def yolox_grid(input_w: int, input_h: int, strides: tuple[int, ...] = STRIDES) -> tuple[np.ndarray, np.ndarray]:
    """Cell offsets ``(N, 2)`` (gx, gy; row-major per stride) and strides ``(N, 1)``, float32."""
    grids, expanded = [], []
    for s in strides:
        gy, gx = np.mgrid[0 : input_h // s, 0 : input_w // s]
        grids.append(np.stack((gx.ravel(), gy.ravel()), 1))
        expanded.append(np.full((gx.size, 1), s))
    grid = np.concatenate(grids).astype(np.float32)
    stride = np.concatenate(expanded).astype(np.float32)
    grid.flags.writeable = stride.flags.writeable = False  # shared through the cache
    return grid, stride


def _class_mask(class_ids: np.ndarray, classes: Iterable[int] | None) -> np.ndarray | None:
    if classes is None:
        return None
    return np.isin(class_ids, np.fromiter(classes, np.int64))


def _xywh_to_xyxy(cxcy: np.ndarray, wh: np.ndarray) -> np.ndarray:
    half = wh / 2
    return np.concatenate((cxcy - half, cxcy + half), axis=1).astype(np.float32, copy=False)


def looks_decoded(output: np.ndarray, input_size: tuple[int, int], strides: tuple[int, ...] = STRIDES) -> bool:
    """True when a YOLOX-shaped output holds box centres in input pixels (decoded in the graph),
    False when it holds grid offsets: decoded, most cells' centres lie within two strides of
    the cell itself; raw offsets (about 0 to 1) do so only for the cells of the first column."""
    pred = output[0] if output.ndim == 3 else output
    grid, stride = yolox_grid(int(input_size[0]), int(input_size[1]), tuple(strides))
    if pred.shape[0] != grid.shape[0]:
        return False
    centres = (grid + 0.5) * stride
    near = np.abs(pred[:, 0:2].astype(np.float32) - centres) <= 2 * stride
    return bool(near.all(axis=1).mean() > 0.5)


def decode_yolox(
    output: np.ndarray,
    input_size: tuple[int, int],
    score: float = 0.3,
    classes: Iterable[int] | None = None,
    strides: tuple[int, ...] = STRIDES,
    decoded: bool = False,
) -> Candidates:
    """Decode a YOLOX ``[1, N, 5+C]`` (or ``[N, 5+C]``) grid output; ``decoded``: its boxes are
    already ``cx, cy, w, h`` in input pixels, and only scoring and the class filter apply."""
    pred = output[0] if output.ndim == 3 else output
    grid, stride = yolox_grid(int(input_size[0]), int(input_size[1]), tuple(strides))
    if pred.shape[0] != grid.shape[0]:
        raise ValueError(
            f"YOLOX output has {pred.shape[0]} rows; a {input_size[0]}x"
            f"{input_size[1]} input with strides {strides} gives {grid.shape[0]}"
        )
    # obj * p <= obj since p <= 1, so the objectness alone prunes most cells exactly and the
    # per-class product is only formed for the few that survive.
    idx = np.flatnonzero(pred[:, 4] >= score)
    p = pred[idx]
    cls_scores = p[:, 5:] * p[:, 4:5]
    class_ids = cls_scores.argmax(axis=1)
    scores = cls_scores[np.arange(len(idx)), class_ids]
    keep = scores >= score
    mask = _class_mask(class_ids, classes)
    if mask is not None:
        keep &= mask
    idx, p, scores, class_ids = idx[keep], p[keep], scores[keep], class_ids[keep]
    if decoded:
        cxcy, wh = p[:, 0:2], p[:, 2:4]
    else:
        s = stride[idx]
        cxcy = (p[:, 0:2] + grid[idx]) * s
        wh = np.exp(p[:, 2:4]) * s
    return Candidates(
        _xywh_to_xyxy(cxcy, wh), scores.astype(np.float32, copy=False), class_ids.astype(np.int64, copy=False)
    )


def decode_ultralytics(output: np.ndarray, score: float = 0.3, classes: Iterable[int] | None = None) -> Candidates:
    """Decode an Ultralytics v8/v11 ``[1, 4+C, N]`` (or ``[4+C, N]``) output."""
    pred = output[0] if output.ndim == 3 else output
    cls = pred[4:]
    # The max over the contiguous (C, N) layout is a fast outer-axis reduction; argmax is
    # then only needed on the surviving columns.
    idx = np.flatnonzero(cls.max(axis=0) >= score)
    sub = cls[:, idx]
    class_ids = sub.argmax(axis=0)
    scores = sub[class_ids, np.arange(len(idx))]
    mask = _class_mask(class_ids, classes)
    if mask is not None:
        idx, class_ids, scores = idx[mask], class_ids[mask], scores[mask]
    box = pred[0:4, idx].T
    return Candidates(
        _xywh_to_xyxy(box[:, 0:2], box[:, 2:4]), scores.astype(np.float32, copy=False), class_ids.astype(np.int64)
    )


def decode_end2end(output: np.ndarray, score: float = 0.3, classes: Iterable[int] | None = None) -> Candidates:
    """Decode an end-to-end ``[1, K, 6]`` (or ``[K, 6]``) output: x1, y1, x2, y2, score, class."""
    pred = output[0] if output.ndim == 3 else output
    keep = pred[:, 4] >= score
    class_ids = pred[:, 5].astype(np.int64)
    mask = _class_mask(class_ids, classes)
    if mask is not None:
        keep &= mask
    return Candidates(pred[keep, 0:4].astype(np.float32), pred[keep, 4].astype(np.float32), class_ids[keep])


def nms(
    boxes: np.ndarray,
    scores: np.ndarray,
    class_ids: np.ndarray | None = None,
    iou: float = 0.45,
    agnostic: bool = True,
    max_det: int = 300,
) -> np.ndarray:
    """Indices kept by greedy NMS, best score first, at most ``max_det``.

    Class-agnostic uses ``cv2.dnn.NMSBoxes``; per-class ``cv2.dnn.NMSBoxesBatched``. IoU is
    the plain continuous one (no YOLOX/Pascal ``+1`` pixel convention).
    """
    if len(boxes) == 0:
        return np.zeros(0, np.intp)
    xywh = np.empty((len(boxes), 4), np.float64)  # Rect2d: no conversion in the binding
    xywh[:, 0:2] = boxes[:, 0:2]
    xywh[:, 2:4] = boxes[:, 2:4] - boxes[:, 0:2]
    scores = np.ascontiguousarray(scores, np.float32)
    # Thresholding is done by the decoders (">="); cv2 only accepts thresholds >= 0 and
    # drops scores <= its threshold, so a zero-score box cannot survive here.
    # cv2's stubs name Sequence[...] where the binding takes arrays as they are (Rect2d above).
    if agnostic or class_ids is None:
        keep = cv2.dnn.NMSBoxes(xywh, scores, 0.0, float(iou))  # type: ignore[arg-type]
    else:
        ids = np.asarray(class_ids, np.int32)
        keep = cv2.dnn.NMSBoxesBatched(xywh, scores, ids, 0.0, float(iou))  # type: ignore[arg-type]
    # top_k in cv2 caps the candidates *before* suppression, so max_det is applied here.
    return np.asarray(keep, np.intp).reshape(-1)[: max(int(max_det), 0)]


def postprocess(
    output: np.ndarray,
    family: str,
    input_size: tuple[int, int],
    score: float = 0.3,
    iou: float = 0.45,
    agnostic: bool = True,
    max_det: int = 300,
    classes: Iterable[int] | None = None,
) -> Candidates:
    """Decode ``output`` of ``family`` and suppress: final boxes in model-input pixels."""
    if output.dtype != np.float32:
        output = output.astype(np.float32)
    if classes is not None and not isinstance(classes, (set, frozenset)):
        classes = set(classes)
    if family in ("yolox", "yolox_decoded"):
        cand = decode_yolox(output, input_size, score, classes, decoded=family == "yolox_decoded")
    elif family == "ultralytics":
        cand = decode_ultralytics(output, score, classes)
    elif family == "end2end":
        cand = decode_end2end(output, score, classes)
        order = np.argsort(-cand.scores, kind="stable")[: max(int(max_det), 0)]
        return cand.take(order)
    else:
        raise ValueError(f"unknown model family {family!r} (known: {', '.join(FAMILIES)})")
    return cand.take(nms(cand.boxes, cand.scores, cand.class_ids, iou, agnostic, max_det))
