"""The detector's side of the lossless credit protocol (shared/credits.py), per camera.

A mixin of DetectorService (service.py), which owns ``s``, ``svc``, ``workers``, ``lossless``,
``givers`` (under ``givers_lock``) and ``credit_pubs``, and answers ``_serves``.
"""

from __future__ import annotations

import zenoh

from shared import messages as m
from shared.credits import CreditGiver


class LosslessCredits:
    """Credits given to each camera (a mixin of DetectorService)."""

    def _on_camera(self, sample: zenoh.Sample) -> None:
        try:
            _, camera_id = self.svc.keys.parse_service(sample.key_expr)
        except ValueError:
            return
        if not self._serves(camera_id):
            return
        with self.givers_lock:
            if sample.kind == zenoh.SampleKind.PUT and camera_id not in self.givers:
                self._add_camera(camera_id)
            elif sample.kind == zenoh.SampleKind.DELETE:
                self.givers.pop(camera_id, None)
                self.credit_pubs.pop(camera_id, None)
        self._send_credits()

    def _add_camera(self, camera_id: str) -> CreditGiver:
        """Under givers_lock: start giving credits to a camera."""
        # Each worker needs a frame in hand and one on its way.
        window = max(self.s.window, self.workers + 1)
        giver = self.givers[camera_id] = CreditGiver(camera_id, self.svc.instance, window, workers=self.workers)
        self.credit_pubs[camera_id] = self.svc.publisher(self.svc.keys.credit(camera_id), m.Credit, express=True)
        return giver

    def _send_credits(self, only: str | None = None) -> None:
        with self.givers_lock:
            for camera_id, giver in self.givers.items():
                if only is None or camera_id == only:
                    self.credit_pubs[camera_id].put(m.encode(giver.credit()))

    def _done(self, frame: m.Frame) -> None:
        if self.lossless:
            with self.givers_lock:
                giver = self.givers.get(frame.camera_id)
                if giver is not None:
                    giver.on_done(frame.seq)
            self._send_credits(frame.camera_id)
