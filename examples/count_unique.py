"""Count distinct objects per camera and class from track events: one `new` per object."""
import collections

import msgspec
import zenoh

import common

args = common.parser(__doc__).parse_args()
seen = collections.defaultdict(set)
with zenoh.open(common.config(args)) as session:
    # Events are published reliably: a FIFO keeps every one, none is skipped.
    sub = session.declare_subscriber(f"{args.prefix}/{args.camera}/events", zenoh.handlers.FifoChannel(1024))
    for sample in sub:
        event = msgspec.msgpack.decode(sample.payload.to_bytes())
        if event["kind"] == "new":
            seen[(event["camera_id"], event["label"])].add((event["tracker"], event["track_id"]))
            counts = {f"{cam}/{label}": len(ids) for (cam, label), ids in sorted(seen.items())}
            print(counts, flush=True)
