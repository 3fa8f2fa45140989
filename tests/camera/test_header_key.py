"""#29: ``<prefix>/<camera>/header`` is declared and sent as what it carries, a FrameHeader (it
was declared as a Frame, so every tool that went by the encoding failed to decode it)."""

from __future__ import annotations

import collections

import msgspec

from services.camera.service import HEADER_ENCODING
from shared import messages as m
from shared.procs import wait_for


def test_the_header_key_carries_frame_headers(mesh):
    seen: dict[str, list] = collections.defaultdict(list)
    subs = [
        mesh.session.declare_subscriber(
            f"vm/cam0/{kind}", lambda s, kind=kind: seen[kind].append((str(s.encoding), s.payload.to_bytes()))
        )
        for kind in ("frame", "header")
    ]
    cam = mesh.start("camera", "camera", "--source", "synthetic:64x48", "--fps", "20")
    try:
        wait_for(lambda: len(seen["header"]) >= 5 and len(seen["frame"]) >= 5, 60, procs=[cam], what="headers")
    finally:
        for sub in subs:
            sub.undeclare()
    assert HEADER_ENCODING == "application/msgpack;visionmesh.FrameHeader/1"
    assert {enc for enc, _ in seen["header"]} == {HEADER_ENCODING}
    assert {enc for enc, _ in seen["frame"]} == {m.Frame.wire_encoding()}
    # As docs/protocol.md has it, a MessagePack array [seq, stamp_ns, assignee, stream, read_ns].
    headers = [msgspec.msgpack.decode(raw) for _, raw in seen["header"]]
    frames = {f.seq: f for f in (m.decode(raw, m.Frame) for _, raw in seen["frame"])}
    for seq, stamp, assignee, stream, read_ns in headers:
        if seq in frames:
            f = frames[seq]
            assert (stamp, assignee, stream, read_ns) == (f.stamp_ns, f.assignee, f.stream, f.read_ns)
    assert any(h[0] in frames for h in headers)
