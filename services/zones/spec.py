"""Zones and lines as the settings TOML declares them (``[[zones]]``, ``[[lines]]``, ``[[ground]]``).

A zone is a polygon, in image pixels of one camera or on the ground plane of a base frame in
metres (optionally with a height range), or a circle on that plane (``circle = [x, y, r]``: the
safety zone around ``base_link``). A line is a segment in image pixels of one camera, or on the
ground plane. ``[[ground]]`` gives a plain RGB camera a ground plane: a homography from image
pixels to metres, or four or more point pairs it is fitted from (``visionmesh calibrate``).

Everything here is checked once, when the settings are read: a bad zone is a one-line
``UsageError`` (exit 2), never a surprise at run time.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import msgspec
from msgspec import Meta

from shared.settings import UsageError

Anchor = Literal["bottom_center", "center", "top_center", "bottom_left", "bottom_right"]
"""The point of a box that decides where an object is; bottom-centre (its feet) by default, as
Frigate and supervision use."""
Point = Annotated[list[float], Meta(min_length=2, max_length=2)]
IMAGE = "image"
"""The frame name of image-pixel shapes; any other frame is a tf frame on the ground plane."""


class ZoneSpec(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    name: Annotated[str, Meta(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$", description="the zone's name")]
    camera: Annotated[str, Meta(description="image zones: the camera whose pixels the polygon is in")] = ""
    frame: Annotated[str, Meta(description="'image', or the tf frame of a ground zone (metres)")] = IMAGE
    polygon: Annotated[list[Point], Meta(description="corners, in order (3 or more)")] = []
    circle: Annotated[list[float], Meta(description="ground zones: [x, y, radius] in metres")] = []
    z_range: Annotated[list[float], Meta(description="ground zones: [min, max] height in metres")] = []
    labels: Annotated[list[str], Meta(description="only these labels count (empty: every label)")] = []
    anchor: Anchor = "bottom_center"
    inertia_s: Annotated[
        float, Meta(ge=0, description="seconds of media time inside (outside) before enter (exit) counts")
    ] = 0.3
    loiter_s: Annotated[float, Meta(ge=0, description="seconds inside before one 'loiter' event (0: none)")] = 0.0

    def check(self) -> ZoneSpec:
        if (len(self.polygon) >= 3) == (len(self.circle) == 3):
            raise UsageError(f"zone {self.name}: give either polygon (3+ corners) or circle [x, y, radius]")
        if self.circle and (self.frame == IMAGE or not self.circle[2] > 0):
            raise UsageError(f"zone {self.name}: a circle is a ground zone with a radius > 0 (set frame)")
        if self.frame == IMAGE and not self.camera:
            raise UsageError(f"zone {self.name}: an image zone names its camera")
        if self.z_range and (len(self.z_range) != 2 or self.z_range[0] > self.z_range[1] or self.frame == IMAGE):
            raise UsageError(f"zone {self.name}: z_range is [min, max] and only for ground zones")
        _check_finite(f"zone {self.name}", [*(v for p in self.polygon for v in p), *self.circle, *self.z_range])
        return self


class LineSpec(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    name: Annotated[str, Meta(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$", description="the line's name")]
    camera: Annotated[str, Meta(description="image lines: the camera whose pixels the line is in")] = ""
    frame: Annotated[str, Meta(description="'image', or the tf frame of a ground line (metres)")] = IMAGE
    start: Annotated[Point, Meta(description="one end of the segment")]
    end: Annotated[Point, Meta(description="the other end; 'in' is from the left of start→end to its right")]
    labels: Annotated[list[str], Meta(description="only these labels count (empty: every label)")] = []
    anchor: Anchor = "bottom_center"
    hysteresis: Annotated[
        float,
        Meta(ge=0, description="distance (px, or m on the ground) past the line before a side counts"),
    ] = 4.0

    def check(self) -> LineSpec:
        if self.frame == IMAGE and not self.camera:
            raise UsageError(f"line {self.name}: an image line names its camera")
        _check_finite(f"line {self.name}", [*self.start, *self.end])
        if self.start == self.end:
            raise UsageError(f"line {self.name}: start and end are the same point")
        return self


class GroundSpec(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    camera: Annotated[str, Meta(description="the camera this ground plane belongs to")]
    frame: Annotated[str, Meta(description="the tf frame the ground positions are in")] = "base_link"
    homography: Annotated[list[float], Meta(description="3x3 image→ground matrix, row-major (9 numbers)")] = []
    points: Annotated[
        list[Annotated[list[float], Meta(min_length=4, max_length=4)]],
        Meta(description="[u, v, x, y] pairs (4+): pixel and its ground position in metres"),
    ] = []

    def check(self) -> GroundSpec:
        if bool(self.homography) == bool(self.points):
            raise UsageError(f"ground {self.camera}: give either homography (9 numbers) or points (4+ pairs)")
        if self.homography and len(self.homography) != 9:
            raise UsageError(f"ground {self.camera}: homography needs 9 numbers, got {len(self.homography)}")
        if self.points and len(self.points) < 4:
            raise UsageError(f"ground {self.camera}: a homography needs 4 or more point pairs")
        _check_finite(f"ground {self.camera}", [*self.homography, *(v for p in self.points for v in p)])
        return self


class ZoneSettings(msgspec.Struct, kw_only=True):
    """The ``[[zones]]``, ``[[lines]]`` and ``[[ground]]`` tables of a settings file."""

    zones: list[ZoneSpec] = []
    lines: list[LineSpec] = []
    ground: list[GroundSpec] = []


def parse_zone_settings(tables: dict) -> ZoneSettings:
    """The zone tables of a parsed settings TOML (other keys ignored), checked; UsageError names
    the first problem."""
    wanted = {k: tables[k] for k in ("zones", "lines", "ground") if k in tables}
    try:
        settings = msgspec.convert(wanted, ZoneSettings)
    except msgspec.ValidationError as exc:
        raise UsageError(f"invalid zone settings: {exc}") from None
    names = [z.name for z in settings.zones] + [line.name for line in settings.lines]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise UsageError(f"invalid zone settings: the name {twice[0]!r} is used twice")
    for zone in settings.zones:
        zone.check()
    for line in settings.lines:
        line.check()
    for ground in settings.ground:
        ground.check()
    return settings


def _check_finite(what: str, values: list[float]) -> None:
    if not all(math.isfinite(v) for v in values):
        raise UsageError(f"{what}: every coordinate must be finite")
