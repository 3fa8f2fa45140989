"""The cameras of a ``visionmesh up`` run: each ``[[cameras]]`` entry of the settings file, or
each ``--source`` (cam0, cam1...), or the one camera of ``[camera]`` / ``--source``."""

from __future__ import annotations

import msgspec

from services.up.preflight import Problems
from shared import assets
from shared.settings import read_toml


class CameraPlan(msgspec.Struct, frozen=True):
    camera_id: str
    source: str
    entry: int | None = None
    """Its [[cameras]] entry in the settings file, which the camera reads itself."""


def cameras(s, settings_file: str, problems: Problems) -> list[CameraPlan]:
    """The cameras of UpSettings ``s``: each [[cameras]] entry of the settings file, or each --source."""
    data = read_toml(settings_file) if settings_file else {}
    entries = data.get("cameras", [])
    entries = [e if isinstance(e, dict) else {} for e in entries] if isinstance(entries, list) else []
    table = data.get("camera", {}) if isinstance(data.get("camera"), dict) else {}
    specs: list[tuple[str, str, int | None]]
    if entries:  # (an entry that is not a table is reported by check_file)
        specs = [
            (str(e.get("camera_id", f"cam{i}")), str(e.get("source", table.get("source", "demo"))), i)
            for i, e in enumerate(entries)
        ]
    else:
        # [camera]'s source and id count where up's own are left at their defaults.
        source = s.source if s.source != "demo" else str(table.get("source", "demo"))
        sources = [source] if isinstance(source, str) else list(source) or ["demo"]
        camera_id = s.camera_id if s.camera_id != "cam0" else str(table.get("camera_id", "cam0"))
        ids = [camera_id] if len(sources) == 1 else [f"cam{i}" for i in range(len(sources))]
        specs = [(cid, src, None) for cid, src in zip(ids, sources)]
    out = []
    for camera_id, source, entry in specs:
        source = problems.check(assets.resolve_source, source, s.assets) or source
        out.append(CameraPlan(camera_id, source, entry))
    seen = [c.camera_id for c in out]
    if len(set(seen)) != len(seen):
        problems.append(f"invalid setting camera_id: {', '.join(seen)} are not all different")
    return out
