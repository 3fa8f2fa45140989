"""``--source synthetic-rgbd`` shows people the model detects (#29): its default scene's figures
are person crops from the assets folder, composited at known depths, so YOLOX-Nano finds each
one (the drawn stand-ins it used before gave nothing, even at score 0.05)."""

from __future__ import annotations

import numpy as np

from services.detector.model import load_model
from services.sources.rgbd import default_scene
from services.sources.synthetic_rgbd import cartoon_figure, person_crop


def _overlap(a, b) -> float:
    """The area of boxes ``a`` and ``b`` in common."""
    return max(0.0, min(a[2], b[2]) - max(a[0], b[0])) * max(0.0, min(a[3], b[3]) - max(a[1], b[1]))


def _area(a) -> float:
    return (a[2] - a[0]) * (a[3] - a[1])


def _in_full_view(truth) -> list:
    """The figures no nearer one hides a fifth of (the scene's people walk to and fro, past each other)."""
    return [
        t
        for t in truth
        if all(
            o is t or o.position_optical[2] >= t.position_optical[2] or _overlap(t.box, o.box) < 0.2 * _area(t.box)
            for o in truth
        )
    ]


def _found(detector, image: np.ndarray, figures) -> int:
    """Figures with a person detection over most of their box (IoU >= 0.5)."""
    boxes = detector.detect(image, score=0.3, classes={0}).boxes.tolist()
    return sum(
        any(_overlap(t.box, b) / (_area(t.box) + _area(b) - _overlap(t.box, b)) >= 0.5 for b in boxes) for t in figures
    )


def test_the_default_scene_shows_people_the_model_finds(shared_data, yolox_model, monkeypatch):
    monkeypatch.setenv("VISIONMESH_ASSETS", str(shared_data))
    assert person_crop(0) is not None  # the assets folder alone is enough: nothing is fetched
    detector = load_model(yolox_model, threads=1)
    scene = default_scene()
    visible, found = 0, 0
    for i, t in enumerate(np.arange(0.0, 9.0, 1.5)):
        image, depth, truth = scene.render(float(t), i)
        assert len(truth) == 3 and depth.dtype == np.uint16
        figures = _in_full_view(truth)
        visible += len(figures)
        found += _found(detector, image, figures)
    assert visible >= 12 and found == visible, (found, visible)


def test_without_the_assets_it_still_renders(monkeypatch, tmp_path):
    monkeypatch.setenv("VISIONMESH_ASSETS", str(tmp_path))  # a folder without images/
    assert person_crop(1) is None
    image, depth, truth = default_scene(320, 240).render(0.0)
    assert image.shape == (240, 320, 3) and len(truth) == 3
    assert cartoon_figure(0).shape == (180, 60, 3)
