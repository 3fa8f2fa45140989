"""Loading an ONNX detector and running it: family recognition, labels, split stages."""

from __future__ import annotations

import ast
import re
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import onnxruntime as ort

from . import decode
from .coco import COCO_CLASSES
from .letterbox import Letterbox, LetterboxTransform, boxes_to_source

_SUPPORTED = "expected YOLOX [1,N,5+C], Ultralytics [1,4+C,N] or end-to-end [1,K,6]"


class ModelError(Exception):
    """A model that cannot be used; ``str()`` is one line naming the problem."""


class UnknownClassError(ModelError, ValueError):
    """A class name (``--classes``) the model does not have."""


@dataclass(slots=True)
class Timings:
    """How long each stage of one ``detect`` took, in milliseconds."""

    preprocess_ms: float = 0.0
    inference_ms: float = 0.0
    postprocess_ms: float = 0.0

    @property
    def total_ms(self) -> float:
        """Preprocess, inference and postprocess together, in milliseconds."""
        return self.preprocess_ms + self.inference_ms + self.postprocess_ms


@dataclass(slots=True)
class Detections:
    """One image's detections in its own pixels, best first, with the model's labels."""

    boxes: np.ndarray  # (N, 4) float32 x1, y1, x2, y2 in source pixels, clipped
    scores: np.ndarray  # (N,) float32, best first
    class_ids: np.ndarray  # (N,) int64
    labels: Sequence[str] = field(default=(), repr=False)
    width: int = 0
    height: int = 0
    timings: Timings | None = None

    def __len__(self) -> int:
        return len(self.scores)

    def label(self, class_id: int) -> str:
        """The name of ``class_id``, or the id as text where the model has no name for it."""
        return self.labels[class_id] if 0 <= class_id < len(self.labels) else str(class_id)

    def to_list(self) -> list[dict]:
        """One JSON-ready dict a detection (class_id, label, score, box), the box rounded to
        0.01 px and the score to 1e-4."""
        boxes = np.round(self.boxes.astype(np.float64), 2).tolist()
        scores = np.round(self.scores.astype(np.float64), 4).tolist()
        return [
            {"class_id": c, "label": self.label(c), "score": s, "box": b}
            for c, s, b in zip(self.class_ids.tolist(), scores, boxes)
        ]


def read_labels(path: str | Path) -> list[str]:
    """One name per line; blank lines are ignored."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as e:
        raise ModelError(f"cannot read labels file: {path} ({e.strerror or e})") from None
    return [line.strip() for line in text.splitlines() if line.strip()]


def _one_line(msg: str, limit: int = 200) -> str:
    msg = re.sub(r"^\[ONNXRuntimeError\]\s*:\s*\d+\s*:\s*\w+\s*:\s*", "", str(msg).strip())
    msg = re.sub(r"^Load model from .*? failed:\s*", "", msg)  # the path is already named
    msg = " ".join(msg.split())
    return msg if len(msg) <= limit else msg[: limit - 3] + "..."


def _resolve_providers(providers: Sequence[str] | None) -> list[str]:
    available = ort.get_available_providers()
    if not providers:
        return ["CPUExecutionProvider"]
    out = []
    for p in providers:
        # Accept short names such as "cuda" or "CPU" for the "...ExecutionProvider" ones.
        key = p.strip().lower().removesuffix("executionprovider")
        match = [a for a in available if a.lower().removesuffix("executionprovider") == key]
        if not match:
            raise ModelError(f"execution provider not available: {p.strip()} (available: {', '.join(available)})")
        out.append(match[0])
    return out


def _metadata(session: ort.InferenceSession) -> dict[str, str]:
    try:
        return dict(session.get_modelmeta().custom_metadata_map)
    except Exception:  # noqa: BLE001 - metadata is optional
        return {}


def _names_from_metadata(meta: dict[str, str], path: Path) -> list[str] | None:
    if "names" not in meta:
        return None
    try:
        names = ast.literal_eval(meta["names"])
        if isinstance(names, dict):
            names = [str(names[k]) for k in sorted(names, key=int)]
        elif isinstance(names, (list, tuple)):
            names = [str(n) for n in names]
        else:
            raise ValueError
    except (ValueError, SyntaxError, TypeError, KeyError):
        raise ModelError(f"unsupported model: metadata 'names' is not a dict or list: {path}") from None
    return names


def _dim(d) -> int | None:
    return d if isinstance(d, int) and d > 0 else None


def _recognise(shape: Sequence, input_size: tuple[int, int], meta_names: list[str] | None) -> tuple[str, int | None]:
    """(family, number of classes or None) from the first output's shape."""
    shown = "[" + ", ".join(str(d) for d in shape) + "]"
    if len(shape) != 3 or _dim(shape[0]) not in (1, None):
        raise ModelError(f"unsupported model: output {shown}; {_SUPPORTED}")
    a, b = _dim(shape[1]), _dim(shape[2])
    w, h = input_size
    grid = decode.num_anchors(w, h)
    grids = {grid, decode.num_anchors(w, h, (8, 16, 32, 64))}  # Ultralytics P6 heads too
    n_names = len(meta_names) if meta_names is not None else None
    # The anchor count ties a layout to the input size, which also tells YOLOX with one
    # class ([1,N,6]) apart from end-to-end ([1,K,6]).
    if b is not None and b >= 6 and (a == grid or (a is None and meta_names is None)):
        return "yolox", b - 5
    if b == 6:
        return "end2end", n_names
    if a is not None and a >= 5 and (b in grids or (n_names is not None and a - 4 == n_names)):
        return "ultralytics", a - 4
    raise ModelError(f"unsupported model: output {shown}; {_SUPPORTED}")


def _check_file(path: Path) -> None:
    if not path.exists():
        raise ModelError(f"model not found: {path}")
    if not path.is_file():
        raise ModelError(f"not an ONNX model: {path} (not a file)")


def _load_error(path: Path, exc: Exception) -> ModelError:
    try:
        with open(path, "rb") as f:
            head = f.read(1)
    except OSError as e:
        return ModelError(f"cannot read model: {path} ({e.strerror or e})")
    # A serialized ModelProto starts with field 1 (ir_version, varint): byte 0x08.
    if head != b"\x08":
        return ModelError(f"not an ONNX model: {path}")
    return ModelError(f"corrupt ONNX model: {path} ({_one_line(str(exc))})")


def load_model(
    path: str | Path,
    *,
    threads: int | None = None,
    providers: list[str] | None = None,
    labels: str | Path | None = None,
    spinning: bool = True,
) -> Detector:
    """Open an ONNX detector; raises :class:`ModelError` with a one-line message."""
    path = Path(path)
    _check_file(path)
    if threads is not None and threads < 0:
        raise ValueError(f"threads must be >= 0 (0 = onnxruntime default), got {threads}")
    opts = ort.SessionOptions()
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    if threads:
        opts.intra_op_num_threads = threads
    if not spinning:
        # Idle intra-op threads busy-wait by default: fast alone, but on a small shared host
        # they steal the cores that the camera, the tracker and Zenoh need.
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    chosen = _resolve_providers(providers)
    try:
        session = ort.InferenceSession(str(path), sess_options=opts, providers=chosen)
    except Exception as e:  # noqa: BLE001 - onnxruntime raises several unrelated types
        raise _load_error(path, e) from None
    meta = _metadata(session)
    task = meta.get("task")
    if task is not None and task != "detect":
        raise ModelError(f"unsupported model: task '{task}'; only detection models are supported")

    inputs = session.get_inputs()
    if len(inputs) != 1 or len(inputs[0].shape) != 4 or _dim(inputs[0].shape[1]) not in (3, None):
        shapes = ", ".join(f"{i.name} {i.shape}" for i in inputs)
        raise ModelError(f"unsupported model: inputs {shapes}; expected one [1,3,H,W] image")
    in_h, in_w = _dim(inputs[0].shape[2]), _dim(inputs[0].shape[3])
    if in_h is None or in_w is None:
        try:
            imgsz = ast.literal_eval(meta["imgsz"])  # Ultralytics: [h, w]
            in_h, in_w = (imgsz, imgsz) if isinstance(imgsz, int) else (imgsz[0], imgsz[1])
        except (KeyError, ValueError, SyntaxError, TypeError, IndexError):
            raise ModelError(
                f"unsupported model: dynamic input size {inputs[0].shape} and no 'imgsz' metadata"
            ) from None
    input_size = (int(in_w), int(in_h))

    meta_names = _names_from_metadata(meta, path)
    output = session.get_outputs()[0]
    family, n_classes = _recognise(output.shape, input_size, meta_names)

    if meta_names is not None:
        names = meta_names
    elif labels is not None:
        names = read_labels(labels)
    else:
        names = list(COCO_CLASSES)
    if n_classes is not None and len(names) != n_classes:
        if meta_names is None and labels is None:
            names = [str(i) for i in range(n_classes)]  # not a COCO model and no names given
        else:
            src = "metadata 'names'" if meta_names is not None else f"labels file {labels}"
            raise ModelError(f"{src} has {len(names)} names; model {path.name} has {n_classes} classes")

    dtype = np.float16 if inputs[0].type == "tensor(float16)" else np.float32
    detector = Detector(
        session,
        path=path,
        family=family,
        input_size=input_size,
        labels=names,
        input_name=inputs[0].name,
        output_name=output.name,
        dtype=dtype,
    )
    if family == "yolox":  # decoded in the graph already? One grey frame tells (decode.looks_decoded)
        w, h = input_size
        probe = detector.infer(detector.preprocess(np.full((h, w, 3), 114, np.uint8))[0])
        if decode.looks_decoded(probe, input_size):
            detector.family = "yolox_decoded"
    return detector


FAMILY_DEFAULTS: dict[str, dict[str, float | bool]] = {
    "yolox": {"score": 0.3, "iou": 0.45, "agnostic": True},  # the YOLOX demo's
    "yolox_decoded": {"score": 0.3, "iou": 0.45, "agnostic": True},
    "ultralytics": {"score": 0.25, "iou": 0.7, "agnostic": False},  # yolo predict's
    "end2end": {"score": 0.25, "iou": 0.7, "agnostic": False},
}
"""Score threshold, NMS IoU and class-agnostic NMS each family's own tools use by default."""


class Detector:
    """One loaded model. Not thread-safe: it reuses one input tensor between calls."""

    def __init__(
        self,
        session: ort.InferenceSession,
        *,
        path: Path,
        family: str,
        input_size: tuple[int, int],
        labels: Sequence[str],
        input_name: str,
        output_name: str,
        dtype=np.float32,
    ):
        self.session = session
        self.path = path
        self.name = path.stem
        self.family = family
        self.input_size = input_size
        self.labels = list(labels)
        self._feed_name = input_name
        self._fetch = [output_name]
        self._style = "yolox" if family.startswith("yolox") else "ultralytics"
        self._dtype = dtype
        self._letterbox = self.preprocessor()

    @property
    def defaults(self) -> dict[str, float | bool]:
        """This model family's default ``score``, ``iou`` and ``agnostic`` (FAMILY_DEFAULTS)."""
        return dict(FAMILY_DEFAULTS[self.family])

    def set_input_size(self, size: int) -> None:
        """``--imgsz``: a model with a dynamic input takes ``size`` x ``size``; a fixed one
        only its own size (ModelError otherwise)."""
        shape = self.session.get_inputs()[0].shape
        if (size, size) == self.input_size:
            return
        if isinstance(shape[2], int) and isinstance(shape[3], int):
            raise ModelError(
                f"{self.name} takes a fixed {shape[3]}x{shape[2]} input; --imgsz {size}"
                " cannot change it (export the model at that size)"
            )
        if size % 32:
            raise ModelError(f"--imgsz {size}: must be a multiple of 32")
        self.input_size = (size, size)
        self._letterbox = self.preprocessor()

    def preprocessor(self) -> Letterbox:
        """A letterbox with an input buffer of its own, for callers that overlap frames."""
        return Letterbox(self.input_size, self._style, dtype=self._dtype)

    def __repr__(self) -> str:
        return (
            f"Detector({self.name!r}, family={self.family!r}, input_size={self.input_size},"
            f" classes={len(self.labels)}, providers={self.session.get_providers()})"
        )

    def class_ids_for(self, names: str | Iterable[str]) -> set[int]:
        """Class ids for names (a list or a comma-separated string); exact, else case-blind."""
        if isinstance(names, str):
            names = names.split(",")
        exact = {n: i for i, n in enumerate(self.labels)}
        folded = {n.casefold(): i for i, n in reversed(list(enumerate(self.labels)))}
        ids = set()
        for raw in names:
            n = raw.strip()
            i = exact.get(n, folded.get(n.casefold()))
            if i is None:
                raise UnknownClassError(f"unknown class name '{n}' (known: {', '.join(self.labels)})")
            ids.add(i)
        return ids

    def preprocess(self, image_bgr: np.ndarray) -> tuple[np.ndarray, LetterboxTransform]:
        """Letterbox into the detector's reused input tensor (valid until the next call)."""
        return self._letterbox(image_bgr)

    def infer(self, tensor: np.ndarray) -> np.ndarray:
        """The model's raw output for one input tensor from ``preprocess`` or a ``preprocessor()``;
        safe to call from several threads at once (the workers share one session)."""
        return self.session.run(self._fetch, {self._feed_name: tensor})[0]

    def postprocess(
        self,
        output: np.ndarray,
        transform: LetterboxTransform,
        score: float = 0.3,
        iou: float = 0.45,
        agnostic: bool = True,
        max_det: int = 300,
        classes: Iterable[int] | None = None,
    ) -> Detections:
        """The detections in ``output``, in the source image's pixels: decoded for the model's
        family, filtered and suppressed.

        Args:
            output: the model's raw output (``infer``).
            transform: the letterbox that made its input, to map the boxes back.
            score: the lowest score kept.
            iou: NMS overlap above which the lower-scored box goes.
            agnostic: NMS across classes (True) or within each class.
            max_det: the most detections kept, best first.
            classes: keep only these class ids (None: all).
        """
        cand = decode.postprocess(
            output,
            self.family,
            self.input_size,
            score=score,
            iou=iou,
            agnostic=agnostic,
            max_det=max_det,
            classes=classes,
        )
        return Detections(
            boxes_to_source(cand.boxes, transform),
            cand.scores,
            cand.class_ids,
            self.labels,
            transform.src_w,
            transform.src_h,
        )

    def detect(self, image_bgr: np.ndarray, **post) -> Detections:
        """preprocess + infer + postprocess, with per-stage timings on the result."""
        t0 = time.perf_counter()
        tensor, transform = self.preprocess(image_bgr)
        t1 = time.perf_counter()
        output = self.infer(tensor)
        t2 = time.perf_counter()
        result = self.postprocess(output, transform, **post)
        t3 = time.perf_counter()
        result.timings = Timings((t1 - t0) * 1e3, (t2 - t1) * 1e3, (t3 - t2) * 1e3)
        return result

    def warmup(self, n: int = 2) -> None:
        """Run ``n`` inferences on a grey frame so first-call allocations are paid up front."""
        w, h = self.input_size
        tensor, _ = self.preprocess(np.full((h, w, 3), 114, np.uint8))
        for _ in range(max(int(n), 0)):
            self.infer(tensor)
