"""Held-out conditions derived from MOTChallenge sequences (#28): what the tuning set lacks.

The tracker's defaults were chosen on four shipped sequences, three of them from a still
camera. A default that only fits those shows up here: each condition is a deterministic
transform (seeded) of a sequence's detections *and* its ground truth, so the scoring stays
exact, and none of them was looked at while choosing a default.

* ``camera_motion``: a smooth random pan and zoom applied to every box of every frame (an
  image-space similarity about the image centre; its speed up to ~25% of the image width a
  second, zoom within +-25%), as a camera on a moving robot or vehicle would see the scene;
* ``dropped_frames``: each frame dropped at random (p = 0.3; live flow on a loaded host);
* ``jittered_thinned``: each detection box jittered by 5% of its size per edge, its score
  by 0.05, and 15% of detections removed (a weaker detector).

``python -m bench.tracker`` scores every tracker on these apart from the sequences as
shipped, and runs the leave-one-sequence-out choice of each tracker feature.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from services.mot.track_mot import FrameDetections, GroundTruth

__all__ = ["CONDITIONS", "Sequence", "camera_motion", "dropped_frames", "jittered_thinned"]


@dataclass(frozen=True)
class Sequence:
    """One sequence as a tracker sees it: detections per frame, rate, the frames to track
    (in order, a subset after a stride or drops) and the ground truth they are scored on."""

    name: str
    dets: dict[int, FrameDetections]
    fps: float
    frames: list[int]
    gt: GroundTruth
    width: float = 1920.0
    height: float = 1080.0


def _smooth(rng: np.random.Generator, t: np.ndarray, amplitude: float, period_s: float) -> np.ndarray:
    """A smooth random curve over times ``t`` (s): three sines of random phase, ~``amplitude``."""
    out = np.zeros_like(t)
    for k in (1.0, 2.3, 4.1):
        out += rng.normal(0, amplitude / k) * np.sin(2 * np.pi * k * t / period_s + rng.uniform(0, 2 * np.pi))
    return out


def _motion(seq: Sequence, rng: np.random.Generator) -> dict[int, tuple[float, float, float]]:
    """Per frame: (scale, dx, dy) of the image-space pan and zoom."""
    frames = np.array(sorted(set(seq.dets) | set(seq.gt.rows[:, 0].astype(int).tolist()) | set(seq.frames)))
    t = frames / seq.fps
    # a pan drifts (integrated speed) plus sways; the zoom breathes slowly
    speed = 0.25 * seq.width * np.tanh(_smooth(rng, t, 1.0, 8.0))
    dt = np.diff(t, prepend=t[0])
    dx = np.cumsum(speed * dt) + _smooth(rng, t, 0.03 * seq.width, 3.0)
    dy = _smooth(rng, t, 0.05 * seq.height, 5.0)
    scale = 1.0 + 0.25 * np.tanh(_smooth(rng, t, 1.0, 10.0))
    return {int(f): (float(s), float(x), float(y)) for f, s, x, y in zip(frames, scale, dx, dy)}


def _move_xyxy(boxes: np.ndarray, s: float, dx: float, dy: float, cx: float, cy: float) -> np.ndarray:
    out = boxes.copy()
    out[:, [0, 2]] = (boxes[:, [0, 2]] - cx) * s + cx + dx
    out[:, [1, 3]] = (boxes[:, [1, 3]] - cy) * s + cy + dy
    return out


def camera_motion(seq: Sequence, seed: int) -> Sequence:
    """The sequence seen by a camera that pans and zooms smoothly at random (boxes and
    ground truth moved alike)."""
    move = _motion(seq, np.random.default_rng(seed))
    cx, cy = seq.width / 2, seq.height / 2
    dets = {f: replace(d, boxes=_move_xyxy(d.boxes, *move[f], cx, cy)) for f, d in seq.dets.items() if f in move}
    rows = seq.gt.rows.copy()
    for f in np.unique(rows[:, 0]).astype(int).tolist():
        at = rows[:, 0] == f
        xyxy = np.column_stack([rows[at, 2:4], rows[at, 2:4] + rows[at, 4:6]])
        moved = _move_xyxy(xyxy, *move[f], cx, cy)
        rows[at, 2:4], rows[at, 4:6] = moved[:, :2], moved[:, 2:] - moved[:, :2]
    return replace(seq, dets=dets, gt=replace(seq.gt, rows=rows))


def dropped_frames(seq: Sequence, seed: int, p: float = 0.3) -> Sequence:
    """Each frame dropped with probability ``p`` (never the first): tracked and scored on
    the frames kept, at their true time stamps."""
    keep = np.random.default_rng(seed).random(len(seq.frames)) >= p
    keep[0] = True
    return replace(seq, frames=[f for f, k in zip(seq.frames, keep) if k])


def jittered_thinned(seq: Sequence, seed: int, jitter: float = 0.05, thin: float = 0.15) -> Sequence:
    """Every detection's edges moved by ``jitter`` of its size (normal), its score by 0.05,
    and a share ``thin`` of detections removed."""
    rng = np.random.default_rng(seed)
    dets = {}
    for f in sorted(seq.dets):
        d = seq.dets[f]
        keep = rng.random(len(d.scores)) >= thin
        b = d.boxes[keep]
        size = (b[:, 2:] - b[:, :2])[:, [0, 1, 0, 1]]
        moved = b + rng.normal(0, jitter, b.shape) * size
        moved[:, 2:] = np.maximum(moved[:, 2:], moved[:, :2] + 1.0)
        scores = np.clip(d.scores[keep] + rng.normal(0, 0.05, keep.sum()), 0.0, 1.0)
        dets[f] = FrameDetections(moved, scores, d.class_ids[keep])
    return replace(seq, dets=dets)


CONDITIONS: dict[str, Callable[[Sequence, int], Sequence]] = {
    "camera motion": camera_motion,
    "dropped frames": dropped_frames,
    "jittered+thinned": jittered_thinned,
}
