"""The detector's live-flow split among its replicas: which frames are this replica's.

Frames are split by seq among the live replicas, found through liveliness: no coordinator, and
a join or leave rebalances at the next frame. A replica counts only while it sends heartbeats
(shared.handlers.ReplicaSet). A mixin of DetectorService (service.py), which owns ``svc``,
``session``, ``replicas``, ``latest`` and ``last_seq``.
"""

from __future__ import annotations

import time

import zenoh

from shared import messages as m


class ReplicaSplit:
    """Which frames are this replica's (a mixin of DetectorService)."""

    def _on_replica(self, sample: zenoh.Sample) -> None:
        try:
            _, instance = self.svc.keys.parse_service(sample.key_expr)
        except ValueError:
            return
        alive = sample.kind == zenoh.SampleKind.PUT
        self.replicas.on_token(instance, alive, time.monotonic())
        if alive and instance != self.svc.instance:
            # Its Status now rather than at its next heartbeat (up to a second): a replica that
            # answers is a real one, and both sides agree on the split before the first frame.
            def on_reply(reply) -> None:
                if reply.ok is not None:
                    self.replicas.on_heartbeat(instance, time.monotonic())

            with self.svc.guard("replica_query"):
                self.session.get(
                    self.svc.keys.stats("detector", instance), zenoh.handlers.Callback(on_reply), timeout=2.0
                )

    def _on_replica_status(self, sample: zenoh.Sample) -> None:
        try:
            _, instance = self.svc.keys.parse_service(sample.key_expr)
        except ValueError:
            return
        self.replicas.on_heartbeat(instance, time.monotonic())

    def _mine(self, seq: int) -> bool:
        return self.replicas.owns(seq, time.monotonic())

    def _on_live_frame(self, sample: zenoh.Sample) -> None:
        """Live: frames of other replicas are dropped here, from the attachment, before they
        can take the newest-wins slot from one of ours."""
        header = m.decode_header(sample.attachment)
        if header is not None and not self._mine(header.seq):
            self.svc.counters["frames_for_other_replicas"] += 1
            return
        self.latest(sample)

    def _count_dropped(self, frame: m.Frame) -> None:
        """Live flow: frames of ours between two we detected were dropped (skipped or lost)."""
        prev = self.last_seq.get(frame.camera_id)
        if prev is not None and prev[0] == frame.stream and frame.seq > prev[1]:
            self.svc.counters["frames_dropped"] += max(
                0, (frame.seq - prev[1]) // len(self.replicas.members(time.monotonic())) - 1
            )
        self.last_seq[frame.camera_id] = (frame.stream, frame.seq)
