"""The bridge's 3D: ``/tf_static``, ``/<cam>/camera_info``, ``/<cam>/detections_3d`` and
``/<cam>/tracks_3d``, from the pipeline's ``vm/<cam>/camera_info`` and the positions the detector
and tracker put on each object (docs/protocol.md, "Depth and 3D").

Nothing here is advertised before depth appears: ``/tf_static`` is declared with the first
transform, and the bridge declares a camera's camera_info and 3D topics with its first CameraInfo
(a camera without depth sends none), so ``ros2 topic list`` shows no topic that never carries data.

``/tf_static`` is one transient-local publisher for the node, as tf2's static broadcaster: each
message holds every camera's transform (base frame -> optical frame) known so far, and a late
subscriber gets the last one from the publisher's cache. It is sent again only when a camera's
transform changes or a new camera brings one.
"""

from __future__ import annotations

import threading

from services.ros2 import wire
from services.ros2.frames import IDENTITY, box_frame, optical_frame_id, transform_of, transform_to
from services.ros2.node import RosNode, RosPublisher
from shared import messages as m
from shared import rosmsg
from shared.geometry import StaticTransform

__all__ = ["IDENTITY", "TF_STATIC_QOS", "Spatial", "box_frame", "optical_frame_id", "transform_of"]

TF_STATIC_QOS = wire.QoS(wire.RELIABLE, wire.TRANSIENT_LOCAL, wire.KEEP_LAST, 1)
"""tf2's StaticBroadcasterQoS: reliable, transient local, keep last 1."""


class Spatial:
    """Keeps each camera's CameraInfo and sends what depends on it."""

    def __init__(self, node: RosNode, svc, distro: str):
        self.node, self.svc, self.distro = node, svc, distro
        self.infos: dict[str, m.CameraInfo] = {}
        self.transforms: dict[str, StaticTransform] = {}  # by child (optical) frame
        self.tf_stamp_ns = 0
        self._lock = threading.Lock()
        self.tf_static: RosPublisher | None = None
        """Declared with the first transform."""

    def on_info(self, info: m.CameraInfo, camera_info_pub: RosPublisher | None, optical_frame: str) -> None:
        """A camera's CameraInfo came: /tf_static if its transform is new, /<cam>/camera_info if watched.
        ``optical_frame``: the camera's frame id (services/ros2/frames.py), which replaces the
        CameraInfo's own name for it."""
        with self._lock:
            self.infos[info.camera_id] = info
            transform = transform_to(info, optical_frame)
            if transform is None or self.transforms.get(transform.child_frame) == transform:
                transform = None  # nothing new for /tf_static
            else:
                self.transforms[transform.child_frame] = transform
                self.tf_stamp_ns = self.tf_stamp_ns or info.stamp_ns
                msg = rosmsg.tf_message(list(self.transforms.values()), self.tf_stamp_ns, distro=self.distro)
        if transform is not None:
            if self.tf_static is None:
                self.tf_static = self.node.publisher(self.node.topic("/tf_static"), rosmsg.TF_MESSAGE, TF_STATIC_QOS)
            self.tf_static.put(rosmsg.serialize(msg, distro=self.distro))
            self.svc.counters["tf_static_sent"] += 1
            self.svc.log.info("/tf_static: %s -> %s", transform.parent_frame, transform.child_frame)
        if camera_info_pub is not None and camera_info_pub.matched():
            camera_info_pub.put(
                rosmsg.serialize(rosmsg.camera_info_msg(info, optical_frame, distro=self.distro), distro=self.distro)
            )
            self.svc.counters["camera_info_sent"] += 1

    def send_3d(self, result: m.Detections | m.Tracks, pub: RosPublisher | None, optical_frame: str) -> None:
        """The objects of ``result`` that carry a position, on ``pub`` (detections_3d or tracks_3d),
        once the camera has sent its CameraInfo (a camera without depth sends none)."""
        info = self.infos.get(result.camera_id)
        if pub is None or info is None or not pub.matched():
            return
        frame, orientation = box_frame(result, info, optical_frame)
        msg = rosmsg.detections3d_msg(result, frame, orientation, distro=self.distro)
        pub.put(rosmsg.serialize(msg, distro=self.distro))
        self.svc.counters["tracks_3d_sent" if isinstance(result, m.Tracks) else "detections_3d_sent"] += 1
