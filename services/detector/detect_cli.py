"""``visionmesh detect SOURCE...``: one-shot detection, in the habits of ``yolo predict``.

Sources: image files and URLs, folders (their images and videos, sorted), videos, recordings,
animated images, webcams (``0``, ``/dev/video0``) and streams (``rtsp://``, ``http://``). With
no ``--model``, YOLOX-Nano from the asset cache (or ``--assets DIR``). Writes JSON Lines, one
object per image or video frame::

    {"image": "a.jpg", "width": 640, "height": 480,
     "detections": [{"class_id": 0, "label": "person", "score": 0.91, "box": [x1, y1, x2, y2]}]}

(video frames add ``"frame": i``), and on stderr a line per image as Ultralytics does
(``image 3/20 name.jpg: 640x480 2 persons, 1 tie, 8.1ms``), then its closing ``Speed:`` line.
Frames are numbered from 1 everywhere (the JSON, stderr, label files, annotated frames), as
Ultralytics numbers them. ``--save`` writes annotated images and, for videos and streams, an
annotated mp4 into ``--save-dir`` (``clip.mp4`` for ``clip.mp4``, ``clip_gif.mp4`` for
``clip.gif``); ``--save-txt`` YOLO labels (``<stem>_<frame>.txt`` for a video's frames). Errors
print one ``visionmesh detect: error: ...`` line and exit with status 2.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import cv2
import msgspec
import numpy as np

from services.sources.detect_inputs import (
    DetectError,
    Item,
    expand,
    frame_count,
    frames,
    read_image,
    source_fps,
)
from shared.settings import UsageError

from .detect_output import (
    VideoSink,
    frame_stem,
    next_run_dir,
    progress_line,
    speed_line,
    video_name,
    write_labels,
    yolo_lines,
)
from .letterbox import as_bgr


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid int value: {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {v}")
    return v


def _unit_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid float value: {text!r}") from None
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f"must be within [0, 1], got {v}")
    return v


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "sources",
        nargs="+",
        metavar="SOURCE",
        help="images, image URLs, folders (images and videos), videos, recordings,"
        " webcams (0, /dev/video0) or streams (rtsp://, http://)",
    )
    parser.add_argument(
        "--model",
        type=Path,
        metavar="PATH",
        help="ONNX detector (YOLOX, Ultralytics v8/v11 or end-to-end); default: YOLOX-Nano from the asset cache",
    )
    parser.add_argument("--assets", metavar="DIR", help="assets folder (models/) instead of the cache")
    parser.add_argument(
        "--labels", type=Path, metavar="FILE", help="class names, one a line (when the model carries none)"
    )
    parser.add_argument(
        "--score",
        "--conf",
        type=_unit_float,
        default=None,
        help="minimum score (default: the model family's: YOLOX 0.3, Ultralytics 0.25)",
    )
    parser.add_argument(
        "--iou",
        type=_unit_float,
        default=None,
        help="NMS IoU threshold (default: the family's: YOLOX 0.45, Ultralytics 0.7)",
    )
    nms = parser.add_mutually_exclusive_group()
    nms.add_argument(
        "--per-class-nms", action="store_true", help="suppress only boxes of the same class (Ultralytics' default)"
    )
    nms.add_argument("--agnostic-nms", action="store_true", help="suppress across classes (YOLOX's default)")
    parser.add_argument(
        "--max-det",
        type=_positive_int,
        default=300,
        help="at most this many detections per image (default: %(default)s)",
    )
    parser.add_argument(
        "--classes", metavar="NAME,NAME", help="keep only these class names, e.g. 'person,traffic light'"
    )
    parser.add_argument(
        "--imgsz",
        type=_positive_int,
        metavar="N",
        help="model input size (models with a dynamic input; default: the model's)",
    )
    parser.add_argument(
        "--vid-stride",
        type=_positive_int,
        default=1,
        metavar="N",
        help="videos and streams: every N-th frame (default: %(default)s)",
    )
    parser.add_argument(
        "--threads",
        type=_positive_int,
        metavar="N",
        help="onnxruntime intra-op threads (default: onnxruntime's choice)",
    )
    parser.add_argument(
        "--providers", metavar="P,P", help="onnxruntime execution providers in priority order (default: CPU)"
    )
    parser.add_argument("--json-out", type=Path, metavar="FILE", help="write the JSON Lines here (default: stdout)")
    parser.add_argument(
        "--save", action="store_true", help="write annotated images, and an annotated mp4 per video, into --save-dir"
    )
    parser.add_argument(
        "--save-txt", action="store_true", help="write YOLO labels (class cx cy w h, normalised) into --save-dir/labels"
    )
    parser.add_argument("--save-conf", action="store_true", help="--save-txt: add each box's score")
    parser.add_argument(
        "--save-dir",
        type=Path,
        metavar="DIR",
        help="where --save and --save-txt write (default: runs/detect/predict, then predict2...)",
    )
    parser.add_argument(
        "--save-annotated",
        type=Path,
        metavar="DIR",
        help="write images with boxes drawn (video frames as <stem>_<i>.jpg)",
    )
    parser.add_argument("--quiet", action="store_true", help="no line per image on stderr")


def _colour(class_id: int) -> tuple[int, int, int]:
    # A fixed, well-spread hue per class so the same class keeps its colour across images.
    hue = (class_id * 47) % 180
    bgr = cv2.cvtColor(np.array([[[hue, 220, 255]]], dtype=np.uint8), cv2.COLOR_HSV2BGR)[0, 0]
    return int(bgr[0]), int(bgr[1]), int(bgr[2])


def draw(image: np.ndarray, dets: list[dict]) -> np.ndarray:
    """A BGR copy of ``image`` with boxes, labels and scores."""
    out = as_bgr(image).copy()
    thick = max(1, round(min(out.shape[:2]) / 300))
    font = 0.4 + 0.1 * thick
    for d in reversed(dets):  # best last, so it is drawn on top
        x1, y1, x2, y2 = (round(v) for v in d["box"])
        colour = _colour(d["class_id"])
        cv2.rectangle(out, (x1, y1), (x2, y2), colour, thick, cv2.LINE_AA)
        text = f"{d['label']} {d['score']:.2f}"
        (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, font, 1)
        ty = y1 - th - base - 2 if y1 - th - base - 2 >= 0 else y1  # inside if no room above
        cv2.rectangle(out, (x1, ty), (x1 + tw + 4, ty + th + base + 2), colour, -1)
        cv2.putText(out, text, (x1 + 2, ty + th + 1), cv2.FONT_HERSHEY_SIMPLEX, font, (0, 0, 0), 1, cv2.LINE_AA)
    return out


def _write_image(path: Path, image: np.ndarray) -> None:
    ok, buf = cv2.imencode(path.suffix or ".jpg", image)
    if not ok:
        raise UsageError(f"cannot encode annotated image: {path}")
    try:
        buf.tofile(path)
    except OSError as e:
        raise UsageError(f"cannot write annotated image: {path} ({e.strerror or e})") from None


def _load(args: argparse.Namespace):
    """(detector, postprocess options): the model given or the default one, and the family's
    own thresholds unless flags say otherwise."""
    from shared import assets

    from .model import ModelError, load_model

    path = args.model or assets.resolve("yolox_nano", args.assets)
    providers = [p for p in (args.providers or "").split(",") if p.strip()] or None
    try:
        det = load_model(path, threads=args.threads, providers=providers, labels=args.labels)
        if args.imgsz:
            det.set_input_size(args.imgsz)
        classes = det.class_ids_for(args.classes) if args.classes is not None else None
    except (ModelError, ValueError) as e:
        raise UsageError(str(e).strip("'\"")) from None
    family = det.defaults
    agnostic = True if args.agnostic_nms else False if args.per_class_nms else family["agnostic"]
    return det, {
        "score": family["score"] if args.score is None else args.score,
        "iou": family["iou"] if args.iou is None else args.iou,
        "agnostic": agnostic,
        "max_det": args.max_det,
        "classes": classes,
    }


class _Outputs:
    """Everything one run writes: JSON Lines, the per-image line, --save, --save-txt and
    --save-annotated."""

    def __init__(self, args: argparse.Namespace):
        self.args = args
        self.encoder = msgspec.json.Encoder()
        self.save_dir = None
        if args.save or args.save_txt:
            self.save_dir = args.save_dir or next_run_dir(Path("runs/detect/predict"))
        self.used: set[str] = set()
        self.video: VideoSink | None = None
        for folder in (self.save_dir, args.save_annotated):
            if folder is not None:
                try:
                    folder.mkdir(parents=True, exist_ok=True)
                except OSError as e:
                    raise UsageError(f"cannot create {folder} ({e.strerror or e})") from None
        try:
            # Closed in close(): it outlives this method.
            out = sys.stdout.buffer if args.json_out is None else open(args.json_out, "wb")  # noqa: SIM115
            self.out = out
        except OSError as e:
            raise UsageError(f"cannot write {args.json_out} ({e.strerror or e})") from None

    def unique(self, name: str) -> str:
        stem, suffix, n = Path(name).stem, Path(name).suffix, 1
        while name in self.used:  # two sources with the same file name
            name, n = f"{stem}_{n}{suffix}", n + 1
        self.used.add(name)
        return name

    def result(self, item: Item, img: np.ndarray, dets: list[dict], frame: int | None) -> None:
        h, w = img.shape[:2]
        record = {"image": item.spec, "width": w, "height": h, "detections": dets}
        if frame is not None:
            record = {"image": item.spec, "frame": frame, "width": w, "height": h, "detections": dets}
        self.out.write(self.encoder.encode(record) + b"\n")
        if self.args.save_annotated is not None:
            name = item.name if frame is None else f"{frame_stem(item.stem, frame)}.jpg"
            _write_image(self.args.save_annotated / self.unique(name), draw(img, dets))
        if self.save_dir is not None:  # --save or --save-txt
            self._save(self.save_dir, item, img, dets, frame)

    def _save(self, save_dir: Path, item: Item, img: np.ndarray, dets: list[dict], frame: int | None) -> None:
        h, w = img.shape[:2]
        if self.args.save_txt:
            stem = item.stem if frame is None else frame_stem(item.stem, frame)
            write_labels(save_dir / "labels" / f"{stem}.txt", yolo_lines(dets, w, h, self.args.save_conf))
        if self.args.save and frame is None:
            _write_image(save_dir / self.unique(item.name), draw(img, dets))
        elif self.args.save:
            if self.video is None:
                fps = source_fps(item) / self.args.vid_stride
                self.video = VideoSink(save_dir / self.unique(video_name(item.name)), fps)
            try:
                self.video.write(draw(img, dets))
            except OSError as e:
                raise UsageError(str(e)) from None

    def end_source(self) -> None:
        self.out.flush()
        if self.video is not None:
            self.video.close()
            self.video = None

    def close(self) -> None:
        self.end_source()
        if self.out is not sys.stdout.buffer:
            self.out.close()
        if self.save_dir is not None and not self.args.quiet:
            print(f"Results saved to {self.save_dir}", file=sys.stderr, flush=True)


def run(args: argparse.Namespace) -> int:
    try:
        items = expand(args.sources)
    except DetectError as e:
        raise UsageError(str(e)) from None
    if not items:
        raise UsageError("no images or videos found in " + ", ".join(args.sources))
    det, post = _load(args)
    outputs = _Outputs(args)

    def report(kind, index, item, img, result, frame=None, frames_total=0) -> None:
        if not args.quiet:
            h, w = img.shape[:2]
            line = progress_line(
                kind,
                index,
                len(items),
                item.spec,
                w,
                h,
                result.to_list(),
                result.timings.inference_ms,
                frame,
                frames_total,
            )
            print(line, file=sys.stderr, flush=True)

    totals = {"preprocess": 0.0, "inference": 0.0, "postprocess": 0.0}
    count = 0

    def timed(img):
        nonlocal count
        result = det.detect(img, **post)
        t = result.timings
        totals["preprocess"] += t.preprocess_ms
        totals["inference"] += t.inference_ms
        totals["postprocess"] += t.postprocess_ms
        count += 1
        return result

    try:
        det.warmup(1)
        for index, item in enumerate(items, 1):
            if item.kind in ("image", "image_url"):
                img = read_image(item)
                result = timed(img)
                outputs.result(item, img, result.to_list(), None)
                report("image", index, item, img, result)
            else:
                total = frame_count(item)
                for i, frame in frames(item, args.vid_stride):
                    result = timed(frame)
                    outputs.result(item, frame, result.to_list(), i + 1)
                    report("video", index, item, frame, result, i + 1, total)
            outputs.end_source()
        if not args.quiet and count:
            w, h = det.input_size
            print(speed_line(totals, count, (1, 3, h, w)), file=sys.stderr, flush=True)
    except DetectError as e:
        raise UsageError(str(e)) from None
    except BrokenPipeError:  # e.g. `| head`: the reader is gone, nothing left to report
        # Point stdout at /dev/null so the interpreter's final flush does not fail again.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except KeyboardInterrupt:
        return 130
    finally:
        try:
            outputs.close()
        except BrokenPipeError:
            pass
    return 0


if __name__ == "__main__":  # python -m services.detector.detect_cli: the same as `visionmesh detect`
    from services.cli import main

    sys.exit(main(["detect", *sys.argv[1:]]))
