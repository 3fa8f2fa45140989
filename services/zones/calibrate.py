"""``visionmesh calibrate``: a plain camera's ground plane from four or more point pairs.

    visionmesh calibrate --camera cam0 --frame base_link \\
        --pair 102,388=0,0 --pair 530,392=2,0 --pair 610,470=2,-1 --pair 40,465=0,-1

Each ``--pair U,V=X,Y`` is a pixel and where it lies on the ground, in metres in ``--frame`` (or
``--pairs FILE``, one ``u v x y`` a line). Prints the fit's reprojection error and the
``[[ground]]`` table to paste into the settings file, which gives the camera metric ground
positions, speeds and base-frame zones without depth.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from services.zones.homography import CalibrationError, fit_ground
from shared.settings import UsageError


def _pair(text: str) -> list[float]:
    try:
        pixel, _, ground = text.partition("=")
        values = [float(v) for v in (*pixel.split(","), *ground.split(","))]
    except ValueError:
        values = []
    if len(values) != 4:
        raise argparse.ArgumentTypeError(f"expected U,V=X,Y (a pixel and its ground position), got {text!r}")
    return values


def _read_pairs(path: Path) -> list[list[float]]:
    try:
        lines = path.read_text().splitlines()
    except OSError as exc:
        raise UsageError(f"cannot read {path} ({exc.strerror or exc})") from None
    pairs = []
    for number, line in enumerate(lines, 1):
        text = line.split("#", 1)[0].replace(",", " ").strip()
        if not text:
            continue
        try:
            values = [float(v) for v in text.split()]
        except ValueError:
            values = []
        if len(values) != 4:
            raise UsageError(f"{path}:{number}: expected 'u v x y', got {line.strip()!r}")
        pairs.append(values)
    return pairs


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--camera", default="cam0", help="the camera the pixels are from (default: %(default)s)")
    parser.add_argument("--frame", default="base_link", help="the tf frame of the ground positions")
    parser.add_argument("--pair", type=_pair, action="append", default=[], metavar="U,V=X,Y")
    parser.add_argument("--pairs", type=Path, metavar="FILE", help="point pairs, one 'u v x y' a line")


def run(args: argparse.Namespace) -> int:
    pairs = list(args.pair) + (_read_pairs(args.pairs) if args.pairs else [])
    try:
        fit = fit_ground(pairs)
    except CalibrationError as exc:
        raise UsageError(str(exc)) from None
    print(
        f"ground plane of {args.camera} from {len(pairs)} point pairs: reprojection error"
        f" rms {fit.rms_error_m * 100:.1f} cm, max {fit.max_error_m * 100:.1f} cm",
        file=sys.stderr,
    )
    numbers = ", ".join(f"{v:.9g}" for v in fit.homography)
    print(f'[[ground]]\ncamera = "{args.camera}"\nframe = "{args.frame}"\nhomography = [{numbers}]')
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="visionmesh calibrate", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))
