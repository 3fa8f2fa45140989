"""``visionmesh info KEY``, as ``ros2 topic info``: a key's message type, its publishers and its
subscribers among the live services.

Who publishes and who subscribes to each stream is the protocol's (docs/protocol.md), so the
roles come from ``ROLES`` and the instances from the live liveliness tokens; the type is read
from the encoding of the samples seen, and whether anything subscribes at all from Zenoh's own
matching status (which also counts your own scripts).
"""

from __future__ import annotations

import threading
import time

from services.tools.discover import pipeline_session, services_found
from shared.keys import Keys

ROLES: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "frame": (("camera",), ("detector", "motion", "ros2", "record", "foxglove")),
    "header": (("camera",), ("monitor",)),
    "detections": (("detector",), ("tracker", "monitor", "ros2", "record", "foxglove")),
    "tracks": (("tracker",), ("monitor", "detector", "ros2", "record", "foxglove")),
    "events": (("tracker",), ("monitor", "record")),
    "credit": (("detector", "tracker"), ("camera",)),
    "ack": (("tracker", "detector"), ("camera",)),
    "depth": (("camera",), ("detector", "record")),
    "camera_info": (("camera",), ("detector", "tracker", "ros2", "record")),
    "motion": (("motion",), ("detector", "monitor", "record")),
    "filtered": (("motion",), ("record", "foxglove")),
    "status": (("*",), ("monitor", "up")),
}
"""stream -> (services that publish it, services that may subscribe to it)."""


def stream_of(key: str, prefix: str) -> str:
    parts = key.removeprefix(prefix + "/").split("/")
    if parts[0] == "svc":
        return "status"
    return parts[1] if len(parts) > 1 else ""


def add_info_arguments(parser) -> None:
    from services.tools.topics import _common

    _common(parser)
    parser.add_argument("key", help="key, e.g. cam0/detections")
    parser.add_argument("--duration", type=float, default=1.5, help="seconds to watch the key (default: %(default)s)")


def add_arguments(parser) -> None:
    add_info_arguments(parser)


def info_main(args) -> int:
    from services.tools.topics import _full_key, _settings, _type_name

    s = _settings(args)
    keys = Keys(s.prefix)
    key = _full_key(args.key, s.prefix)
    publishers, subscribers = ROLES.get(stream_of(key, s.prefix), ((), ()))
    with pipeline_session(s) as (session, _):
        seen: dict[str, int] = {}
        lock = threading.Lock()

        def on_sample(sample) -> None:
            with lock:
                encoding = _type_name(str(sample.encoding))
                seen[encoding] = seen.get(encoding, 0) + 1

        sub = session.declare_subscriber(key, on_sample)
        probe = session.declare_publisher(key)  # never puts: only asks whether anyone listens
        time.sleep(args.duration)
        matching = probe.matching_status.matching
        probe.undeclare()
        sub.undeclare()
        tokens = services_found(session, keys, 1.0)  # asked again: the first answer may be partial
    live = sorted(keys.parse_service(t) for t in tokens)
    print(f"Key: {key}")
    print(f"Type: {', '.join(seen) or 'unknown (nothing published while watching)'}")
    print(f"Rate: {sum(seen.values()) / args.duration:.1f} msg/s")
    for title, roles in (("Publisher", publishers), ("Subscriber", subscribers)):
        found = [f"{svc}/{inst}" for svc, inst in live if "*" in roles or svc in roles]
        if title == "Subscriber" and not found and matching:
            found = ["(unnamed: a script or tool)"]
        print(f"{title} count: {len(found)}")
        for name in found:
            print(f"  {name}")
    print(f"Subscribers matched by Zenoh: {'yes' if matching else 'none'}")
    return 0


if __name__ == "__main__":  # python -m services.tools.info KEY: as visionmesh info KEY
    import sys

    from services.cli import main

    sys.exit(main(["info", *sys.argv[1:]]))
