"""A seeded generator of malformed visionmesh payloads, each labelled with why it must fail.

Every case starts from a valid message of the type a key carries and breaks it one way: random
bytes, a truncated or over-long MessagePack, a field of the wrong type or missing, the wrong
schema name or version in the Zenoh encoding, frame data that does not fit width x height,
non-finite, negative or inverted boxes, absurd sizes, or a payload over the size limit. The
verdict is known by construction (``rejected_by``), so the tests can check the decoder against
it as well as count what the services reject.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

import msgspec
import numpy as np

from shared import messages as m
from tests import samples

INT64_MAX = m.INT64_MAX
UINT64_MAX = 2**64 - 1


@dataclass(frozen=True)
class Case:
    label: str
    payload: bytes
    encoding: str
    """The Zenoh encoding to publish with; "" publishes with none (``zenoh/bytes``)."""
    rejected_by: str | None = "decode"
    """"size" (over the limit), "decode" (``messages.decode``), "pixels" (decodes, but the
    image does not) or None (valid)."""
    attachment: bytes | None = None
    header_ok: bool = False
    """The attachment is a valid FrameHeader: header-only consumers accept the frame."""


def _plain(msg: m.Message) -> dict:
    """The message as the map a MessagePack library sees (bytes stay bytes)."""
    return msgspec.msgpack.decode(m.encode(msg))


def _required(msg_type: type[m.Message]) -> list[str]:
    return [
        f.name
        for f in msgspec.structs.fields(msg_type)
        if f.default is msgspec.NODEFAULT and f.default_factory is msgspec.NODEFAULT
    ]


def _pack(obj) -> bytes:
    return msgspec.msgpack.encode(obj)


_NON_FINITE = (math.nan, math.inf, -math.inf)


class Fuzzer:
    def __init__(self, seed: int, max_payload: int, camera_id: str = "cam0"):
        self.rng = random.Random(seed)
        self.max_payload = max_payload
        self.camera_id = camera_id
        self.seq = 0

    # -- valid messages to break ------------------------------------------------------------------
    def valid(self, msg_type: type[m.Message]) -> m.Message:
        r, cam = self.rng, self.camera_id
        self.seq += 1
        seq, stamp = self.seq, 1_700_000_000_000_000_000 + self.seq * 33_000_000
        if msg_type is m.Frame:
            w, h = r.randint(1, 16), r.randint(1, 12)
            pixels = np.frombuffer(r.randbytes(w * h * 3), np.uint8).reshape(h, w, 3)
            return samples.bgr_frame(pixels, cam, seq, stamp, stream="fz")
        if msg_type is m.Detections:
            objects = [self._detection() for _ in range(r.randint(1, 4))]
            timings = {"preprocess_ms": 1.0, "inference_ms": 2.0, "postprocess_ms": 0.5}
            return samples.detections(objects, cam, seq, stamp, model="fz", instance="fz", publish_ns=stamp, **timings)
        if msg_type is m.Tracks:
            objects = [
                samples.track(i, self._box(), 0.8, velocity=[1.0, -2.0], age_s=1.5, hits=4)
                for i in range(r.randint(1, 3))
            ]
            times = {"detections_publish_ns": stamp, "tracking_ms": 0.3, "publish_ns": stamp}
            return samples.tracks(objects, cam, seq, stamp, **times)
        if msg_type is m.TrackEvent:
            return samples.event(
                "new",
                3,
                cam,
                seq,
                stamp,
                event_id=seq,
                tracker="fz#1",
                frames_seen=3,
                best_box=self._box(),
            )
        if msg_type is m.Credit:
            return m.Credit(
                camera_id=cam, consumer="fz", free=r.randint(0, 4), stream="fz", received=seq, done=[seq - 1, seq]
            )
        if msg_type is m.Ack:
            return m.Ack(camera_id=cam, stream="fz", tracker_run="fz1", retired_below=seq, applied_below=seq + 1)
        if msg_type is m.DepthFrame:
            w, h = r.randint(1, 16), r.randint(1, 12)
            return m.DepthFrame(
                camera_id=cam,
                seq=seq,
                stamp_ns=stamp,
                stream="fz",
                width=w,
                height=h,
                encoding="16UC1",
                data=memoryview(r.randbytes(w * h * 2)),
            )
        if msg_type is m.CameraInfo:
            return m.CameraInfo(
                camera_id=cam,
                stamp_ns=stamp,
                width=640,
                height=480,
                fx=500.0,
                fy=500.0,
                cx=320.0,
                cy=240.0,
                distortion_model="plumb_bob",
                d=[0.1, -0.05, 0.0, 0.0, 0.01],
            )
        if msg_type is m.Motion:
            return m.Motion(
                camera_id=cam,
                seq=seq,
                stamp_ns=stamp,
                stream="fz",
                width=640,
                height=480,
                boxes=[self._box()],
                moving_fraction=r.uniform(0, 1),
            )
        if msg_type is m.ZoneEvent:
            kind = r.choice(["enter", "exit", "loiter", "cross"])
            return m.ZoneEvent(
                camera_id=cam, tracker="fz#1", kind=kind, zone="bay", direction="in" if kind == "cross" else "",
                track_id=3, label="person", seq=seq, stamp_ns=stamp, dwell_s=r.uniform(0, 9), speed_mps=r.uniform(0, 3),
            )  # fmt: skip
        if msg_type is m.Status:
            return samples.status(
                "camera",
                "fz",
                "ready",
                stamp,
                host="fz",
                started_ns=stamp,
                counters={"frames": seq},
                gauges={"fps": 10.0},
                info={"camera_id": cam},
            )
        raise TypeError(msg_type)

    def _box(self) -> list[float]:
        r = self.rng
        x1, y1 = r.uniform(0, 500), r.uniform(0, 350)
        return [x1, y1, x1 + r.uniform(1, 100), y1 + r.uniform(1, 100)]

    def _detection(self) -> m.Detection:
        return m.Detection(class_id=0, label="person", score=self.rng.uniform(0.3, 1.0), box=self._box())

    # -- the cases ------------------------------------------------------------------------------
    def cases(self, msg_type: type[m.Message], n: int, *, oversize: int = 3, headers: str = "none") -> list[Case]:
        """``n`` invalid payloads for a key carrying ``msg_type``, ``oversize`` of them over the
        size limit. ``headers`` (frames): "none", "valid", "garbage" or "mixed" attachments."""
        makers = self._makers(msg_type)
        out = [self._oversize(msg_type) for _ in range(oversize)]
        while len(out) < n:
            out.append(self.rng.choice(makers)(msg_type))
        self.rng.shuffle(out)
        return [self._with_header(c, headers) for c in out] if msg_type is m.Frame else out

    def _makers(self, msg_type):
        generic = [
            self._random_bytes,
            self._truncated,
            self._trailing,
            self._not_a_map,
            self._wrong_type,
            self._missing_field,
            self._wrong_encoding,
        ]
        specific = {
            m.Frame: [
                self._frame_size_mismatch,
                self._frame_absurd,
                self._frame_bad_jpeg,
                self._frame_undecodable_jpeg,
                self._bad_enum,
            ],
            m.Detections: [self._det_bad_box, self._det_bad_score, self._det_absurd, self._det_overflow],
            m.Tracks: [self._tracks_non_finite, self._bad_enum],
            m.TrackEvent: [self._event_non_finite, self._event_times, self._bad_enum],
            m.Credit: [self._credit_bad],
            m.Ack: [self._ack_bad],
            m.DepthFrame: [self._depth_bad],
            m.CameraInfo: [self._camera_info_bad],
            m.Motion: [self._motion_bad],
            m.ZoneEvent: [self._zone_bad, self._bad_enum],
            m.Status: [self._status_bad, self._bad_enum],
        }[msg_type]
        # The type-specific breakages weigh as much as the generic ones together.
        return generic + specific * max(1, len(generic) // len(specific))

    def _case(self, label, payload, msg_type, rejected_by="decode", encoding=None) -> Case:
        return Case(label, payload, msg_type.wire_encoding() if encoding is None else encoding, rejected_by)

    def _oversize(self, msg_type) -> Case:
        extra = self.rng.randint(1, self.max_payload // 2)
        if self.rng.random() < 0.5:
            return self._case("oversize", self.rng.randbytes(self.max_payload + extra), msg_type, "size")
        return self._case("oversize_valid", self.oversize_valid(msg_type, extra), msg_type, "size")

    def oversize_valid(self, msg_type, extra: int = 1) -> bytes:
        """A message ``extra`` bytes over the limit; for Status, Frame and TrackEvent (up to the
        1 MiB thumbnail) it would decode and validate, so only a size check made before decoding
        rejects it. Other types' text fields are bounded by the schema, so theirs would not."""
        d = _plain(self.valid(msg_type))
        target = self.max_payload + extra
        if msg_type is m.Status:  # every string is bounded: the bulk is many long counter names
            d["counters"] = {}
            while target - len(_pack(d)) > 200:  # about 103 bytes an entry
                d["counters"][f"{len(d['counters']):06d}".ljust(100, "x")] = 0
            d["host"] = ""
        elif msg_type is m.Frame:  # a JPEG's data has no fixed size
            d.update(encoding="jpeg", data=b"\xff\xd8\xff\xd9")
        holder = d["tracks"][0] if msg_type is m.Tracks else d
        field = {
            m.Frame: "data",
            m.Detections: "model",
            m.Tracks: "label",
            m.TrackEvent: "thumbnail_jpeg",
            m.Credit: "stream",
            m.Ack: "stream",
            m.Status: "host",
            m.DepthFrame: "data",
            m.CameraInfo: "frame_id",
            m.Motion: "stream",
            m.ZoneEvent: "zone",
        }[msg_type]
        for _ in range(4):  # the pad's own length prefix may grow by a few bytes: trim again
            pad = target - len(_pack(d))
            filler = b"\0" if isinstance(holder[field], bytes) else "x"
            holder[field] = holder[field] + filler * pad if pad >= 0 else holder[field][:pad]
        return _pack(d)

    def _random_bytes(self, t) -> Case:
        return self._case("random_bytes", self.rng.randbytes(self.rng.randint(0, 300)), t)

    def _truncated(self, t) -> Case:
        full = m.encode(self.valid(t))
        return self._case("truncated", full[: self.rng.randrange(len(full))], t)

    def _trailing(self, t) -> Case:
        return self._case("trailing_bytes", m.encode(self.valid(t)) + self.rng.randbytes(self.rng.randint(1, 16)), t)

    def _not_a_map(self, t) -> Case:
        value = self.rng.choice([[], [1, 2, 3], 7, -1, "frame", None, True, b"\x00\x01", 1.5])
        return self._case("not_a_map", _pack(value), t)

    def _wrong_type(self, t) -> Case:
        d = _plain(self.valid(t))
        name = self.rng.choice(sorted(d))
        d[name] = self._wrong_value(d[name])
        return self._case(f"wrong_type:{name}", _pack(d), t)

    def _wrong_value(self, value):
        r = self.rng
        if isinstance(value, bool):
            return r.choice(["true", 1.5, [True]])
        if isinstance(value, int):
            return r.choice([str(value), value + 0.5, [value], None, {"v": value}])
        if isinstance(value, float):
            return r.choice([str(value), [value], None, {"v": value}])
        if isinstance(value, str):
            return r.choice([7, 1.5, [value], None, {"v": value}])
        if isinstance(value, bytes):
            return r.choice([7, [1, 2], None, {"v": 1}])
        if isinstance(value, list):
            return r.choice(["list", 7, None, {"v": 1}])
        if isinstance(value, dict):
            return r.choice(["map", 7, [1]])
        return 7

    def _missing_field(self, t) -> Case:
        d = _plain(self.valid(t))
        name = self.rng.choice(_required(t))
        del d[name]
        return self._case(f"missing:{name}", _pack(d), t)

    def _wrong_encoding(self, t) -> Case:
        name = t.__name__
        others = [o.wire_encoding() for o in m.MESSAGE_TYPES if o is not t]
        encoding = self.rng.choice(
            others
            + [
                f"application/msgpack;visionmesh.{name}/2",
                f"application/msgpack;visionmesh.{name}/0",
                f"application/msgpack;VisionMesh.{name}/1",
                f"application/msgpack;visionmesh.{name}/1 ",
                "application/msgpack",
                "application/json",
                "text/plain",
                "",
            ]
        )
        return self._case("wrong_encoding", m.encode(self.valid(t)), t, encoding=encoding)

    def _bad_enum(self, t) -> Case:
        d = _plain(self.valid(t))
        field = {m.Frame: "encoding", m.Tracks: None, m.TrackEvent: "kind", m.Status: "state", m.ZoneEvent: "kind"}[t]
        if field is None:  # Tracks: a track's state
            d["tracks"][0]["state"] = self.rng.choice(["gone", "", "TRACKED"])
        else:
            d[field] = self.rng.choice(["bgr9", "", "NEW", "ended", "ready "])
        return self._case("bad_enum", _pack(d), t)

    # -- frames --------------------------------------------------------------------------------
    def _frame_size_mismatch(self, t) -> Case:
        d = _plain(self.valid(t))
        how = self.rng.choice(["short", "long", "width", "height", "mono"])
        if how == "short":
            d["data"] = d["data"][: -self.rng.randint(1, len(d["data"]))]
        elif how == "long":
            d["data"] += self.rng.randbytes(self.rng.randint(1, 64))
        elif how in ("width", "height"):
            d[how] += self.rng.randint(1, 1000)
        else:
            d["encoding"] = "mono8"  # 1 byte a pixel: the bgr8 data is three times too long
        return self._case(f"frame_size:{how}", _pack(d), t)

    def _frame_absurd(self, t) -> Case:
        d = _plain(self.valid(t))
        field = self.rng.choice(["width", "height", "seq", "stamp_ns"])
        if field in ("width", "height"):
            d[field] = self.rng.choice([0, -1, 16385, 2**31, UINT64_MAX, -(2**63)])
        else:
            d[field] = self.rng.choice([-1, -(2**63)])
        return self._case(f"frame_absurd:{field}", _pack(d), t)

    def _frame_bad_jpeg(self, t) -> Case:
        d = _plain(self.valid(t))
        d["encoding"] = "jpeg"
        d["data"] = self.rng.choice([b"", b"\xff", b"PNG\r\n"]) + self.rng.randbytes(self.rng.randint(0, 64))
        if d["data"][:2] == b"\xff\xd8":
            d["data"] = b"\x00" + d["data"]
        return self._case("jpeg_no_marker", _pack(d), t)

    def _frame_undecodable_jpeg(self, t) -> Case:
        d = _plain(self.valid(t))
        d["encoding"] = "jpeg"
        d["data"] = b"\xff\xd8" + self.rng.randbytes(self.rng.randint(2, 200))
        return self._case("jpeg_undecodable", _pack(d), t, "pixels")

    def _with_header(self, case: Case, headers: str) -> Case:
        r = self.rng
        mode = r.choice(["valid", "valid", "none", "garbage"]) if headers == "mixed" else headers
        if mode == "none":
            return case
        if mode == "garbage":
            bad = r.choice(
                [
                    r.randbytes(r.randint(0, 24)),
                    _pack(["seq", 1, ""]),
                    _pack({"seq": 1}),
                    _pack([1]),
                    _pack([1, 2, 3, 4]),
                ]
            )
            return Case(case.label, case.payload, case.encoding, case.rejected_by, bad, False)
        self.seq += 1
        seq = r.choice([self.seq, self.seq, r.randint(0, INT64_MAX), -5])
        header = m.encode_header(m.FrameHeader(seq, 1_700_000_000_000_000_000 + self.seq, "fz"))
        return Case(case.label, case.payload, case.encoding, case.rejected_by, header, True)

    # -- detections, tracks, events -------------------------------------------------------------------
    def _det_bad_box(self, t) -> Case:
        d = _plain(self.valid(t))
        det = self.rng.choice(d["detections"])
        x1, y1, x2, y2 = det["box"]
        how = self.rng.choice(["nan", "inf", "negative", "inverted", "outside", "length"])
        if how in ("nan", "inf"):
            det["box"][self.rng.randrange(4)] = self.rng.choice(_NON_FINITE) if how == "inf" else math.nan
        elif how == "negative":
            det["box"] = [-self.rng.uniform(2, 1e6), y1, x2, y2]
        elif how == "inverted":
            det["box"] = [x2, y1, x1, y2] if self.rng.random() < 0.5 else [x1, y2, x2, y1]
        elif how == "outside":
            det["box"] = [x1, y1, d["width"] + self.rng.uniform(2, 1e9), y2]
        else:
            det["box"] = det["box"][: self.rng.choice([0, 1, 2, 3])] or det["box"] + [1.0, 2.0]
        return self._case(f"det_box:{how}", _pack(d), t)

    def _det_bad_score(self, t) -> Case:
        d = _plain(self.valid(t))
        self.rng.choice(d["detections"])["score"] = self.rng.choice([*_NON_FINITE, -0.5, 1.5, 1e300])
        return self._case("det_score", _pack(d), t)

    def _det_absurd(self, t) -> Case:
        d = _plain(self.valid(t))
        field = self.rng.choice(["width", "height", "seq", "stamp_ns", "class_id"])
        if field == "class_id":
            d["detections"][0]["class_id"] = -1
        elif field in ("width", "height"):
            d[field] = self.rng.choice([0, -1, 16385, UINT64_MAX])
        else:
            d[field] = -1
        return self._case(f"det_absurd:{field}", _pack(d), t)

    def _det_overflow(self, t) -> Case:
        # Beyond int64: no numpy (or C, Rust, Java) consumer can hold these.
        d = _plain(self.valid(t))
        if self.rng.random() < 0.5:
            d["stamp_ns"] = self.rng.choice([INT64_MAX + 1, UINT64_MAX])
        else:
            d["detections"][0]["class_id"] = self.rng.choice([INT64_MAX + 1, UINT64_MAX])
        return self._case("det_overflow", _pack(d), t)

    def _tracks_non_finite(self, t) -> Case:
        d = _plain(self.valid(t))
        track = self.rng.choice(d["tracks"])
        field = self.rng.choice(["box", "velocity", "score"])
        if field == "score":
            track["score"] = self.rng.choice(_NON_FINITE)
        else:
            track[field][self.rng.randrange(len(track[field]))] = self.rng.choice(_NON_FINITE)
        return self._case(f"tracks_non_finite:{field}", _pack(d), t)

    def _event_non_finite(self, t) -> Case:
        d = _plain(self.valid(t))
        if self.rng.random() < 0.5:
            d["best_score"] = self.rng.choice(_NON_FINITE)
        else:
            d["best_box"][self.rng.randrange(4)] = self.rng.choice(_NON_FINITE)
        return self._case("event_non_finite", _pack(d), t)

    def _event_times(self, t) -> Case:
        d = _plain(self.valid(t))
        d["last_seen_ns"] = d["first_seen_ns"] - self.rng.randint(1, 10**12)
        return self._case("event_times", _pack(d), t)

    # -- credits, status ---------------------------------------------------------------------------
    def _ack_bad(self, t) -> Case:
        d = _plain(self.valid(t))
        how = self.rng.choice(["retired_negative", "applied_text", "run_with_slash", "stream_empty"])
        if how == "retired_negative":
            d["retired_below"] = -self.rng.randint(1, 10**6)
        elif how == "applied_text":
            d["applied_below"] = "12"
        elif how == "run_with_slash":
            d["tracker_run"] = "a/b"
        else:
            d["stream"] = ""
        return self._case(f"ack:{how}", _pack(d), t)

    def _depth_bad(self, t) -> Case:
        d = _plain(self.valid(t))
        how = self.rng.choice(["size_mismatch", "encoding"])
        if how == "size_mismatch":
            d["data"] = bytes(len(d["data"]) + self.rng.choice([-2, 1, 2, 100]))
        else:
            d["encoding"] = self.rng.choice(["bgr8", "16UC3", ""])
        return self._case(f"depth:{how}", _pack(d), t)

    def _camera_info_bad(self, t) -> Case:
        d = _plain(self.valid(t))
        how = self.rng.choice(["fx_zero", "fy_negative", "model", "d_long"])
        if how == "fx_zero":
            d["fx"] = 0.0
        elif how == "fy_negative":
            d["fy"] = -500.0
        elif how == "model":
            d["distortion_model"] = "fisheye9"
        else:
            d["d"] = [0.0] * 9
        return self._case(f"camera_info:{how}", _pack(d), t)

    def _motion_bad(self, t) -> Case:
        d = _plain(self.valid(t))
        how = self.rng.choice(["fraction_over_1", "box_short", "box_nan"])
        if how == "fraction_over_1":
            d["moving_fraction"] = 1.5
        elif how == "box_short":
            d["boxes"] = [[1.0, 2.0, 3.0]]
        else:
            d["boxes"] = [[math.nan, 0.0, 1.0, 1.0]]
        return self._case(f"motion:{how}", _pack(d), t)

    def _zone_bad(self, t) -> Case:
        d = _plain(self.valid(t))
        how = self.rng.choice(["dwell_nan", "speed_inf", "dwell_negative", "zone_name", "direction"])
        if how == "dwell_nan":
            d["dwell_s"] = math.nan
        elif how == "speed_inf":
            d["speed_mps"] = math.inf
        elif how == "dwell_negative":
            d["dwell_s"] = -1.0
        elif how == "zone_name":
            d["zone"] = "bay/../x"
        else:
            d["direction"] = "sideways"
        return self._case(f"zone:{how}", _pack(d), t)

    def _credit_bad(self, t) -> Case:
        d = _plain(self.valid(t))
        how = self.rng.choice(["free_negative", "free_huge", "received_negative", "done_types"])
        if how == "free_negative":
            d["free"] = -self.rng.randint(1, 10**6)
        elif how == "free_huge":
            d["free"] = self.rng.choice([1025, 2**31, UINT64_MAX])
        elif how == "received_negative":
            d["received"] = -1
        else:
            d["done"] = self.rng.choice([["1"], [1.5], [None], "1,2"])
        return self._case(f"credit:{how}", _pack(d), t)

    def _status_bad(self, t) -> Case:
        d = _plain(self.valid(t))
        how = self.rng.choice(["service", "counters", "info", "gauges"])
        if how == "service":
            d["service"] = self.rng.choice(["bogus", "", "Camera"])
        elif how == "counters":
            d["counters"] = {"frames": self.rng.choice(["1", 1.5, None])}
        elif how == "info":
            d["info"] = {"last_seq": self.rng.choice([1, None, ["1"]])}
        else:
            d["gauges"] = {"fps": self.rng.choice(["fast", None, [1.0]])}
        return self._case(f"status:{how}", _pack(d), t)
