"""A stand-in ROS 2 robot for the tests, written from rmw_zenoh's documented wire format
(../shared/ros2-notes.md, rmw_zenoh docs/design.md), NOT from the bridge's helpers: a router
configured like rmw_zenohd, nodes with their liveliness tokens, a camera node publishing
rosbags-encoded Images with 33-byte attachments, and a subscriber that decodes with rosbags."""

from __future__ import annotations

import struct
import threading
import time
from typing import ClassVar

import cv2
import numpy as np
import xxhash
import zenoh
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from shared.zsession import closed_config

TS = get_typestore(Stores.ROS2_JAZZY)
IMAGE_HASH = "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47"
DET_HASH = "RIHS01_214274120007f4a683866481336b70310268cfa107aebe9d594a6acf75bda968"
IMAGE_DDS, DET_DDS = "sensor_msgs::msg::dds_::Image_", "vision_msgs::msg::dds_::Detection2DArray_"
DET3D_HASH = "RIHS01_793f5eab9595ac1c0da07873cc859db42eae51f0ee76056db8562515d830e018"
INFO_HASH = "RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275"
DET3D_DDS, INFO_DDS = "vision_msgs::msg::dds_::Detection3DArray_", "sensor_msgs::msg::dds_::CameraInfo_"
TF_DDS = "tf2_msgs::msg::dds_::TFMessage_"
TF_HASH = TS.hash_rihs01("tf2_msgs/msg/TFMessage")  # rosbags, from the message definitions
VISION_MSGS = {  # vision_msgs 4.x, for rosbags to decode what arrives (the definitions in the notes)
    "vision_msgs/msg/Point2D": "float64 x\nfloat64 y\n",
    "vision_msgs/msg/Pose2D": "vision_msgs/Point2D position\nfloat64 theta\n",
    "vision_msgs/msg/BoundingBox2D": "vision_msgs/Pose2D center\nfloat64 size_x\nfloat64 size_y\n",
    "vision_msgs/msg/ObjectHypothesis": "string class_id\nfloat64 score\n",
    "vision_msgs/msg/ObjectHypothesisWithPose": (
        "vision_msgs/ObjectHypothesis hypothesis\ngeometry_msgs/PoseWithCovariance pose\n"
    ),
    "vision_msgs/msg/Detection2D": "std_msgs/Header header\nvision_msgs/ObjectHypothesisWithPose[] results\n"
    "vision_msgs/BoundingBox2D bbox\nstring id\n",
    "vision_msgs/msg/Detection2DArray": "std_msgs/Header header\nvision_msgs/Detection2D[] detections\n",
    "vision_msgs/msg/BoundingBox3D": "geometry_msgs/Pose center\ngeometry_msgs/Vector3 size\n",
    "vision_msgs/msg/Detection3D": "std_msgs/Header header\nvision_msgs/ObjectHypothesisWithPose[] results\n"
    "vision_msgs/BoundingBox3D bbox\nstring id\n",
    "vision_msgs/msg/Detection3DArray": "std_msgs/Header header\nvision_msgs/Detection3D[] detections\n",
}
VIDEO = "videos/one-by-one-person-detection.mp4"
FIRST_FRAME, FRAMES = 100, 30  # people are in view from frame ~70 on
BASE_STAMP = 1_600_000_000_000_000_000  # far from the wall clock: proves the ROS stamp is carried
PERIOD_NS = 200_000_000  # 5 fps: the detector keeps up on a busy 2-core machine


def register_vision_msgs():
    types = {}
    for name, text in VISION_MSGS.items():
        types.update(get_types_from_msg(text, name))
    TS.register(types)


def router_config(endpoint: str) -> zenoh.Config:
    """As rmw_zenohd ships it: a router, multicast scouting off, gossip on, no brokering between peers."""
    gossip_no_brokering = ["scouting/gossip/enabled:true", "routing/router/peers_failover_brokering:false"]
    return closed_config(listen=[endpoint], mode="router", cfg=gossip_no_brokering)


class FakeNode:
    """A ROS 2 node as rmw_zenoh makes one: a peer session, a node token, endpoint tokens."""

    def __init__(self, endpoint: str, name: str):
        # rmw_zenoh's nodes listen on localhost only
        self.session = zenoh.open(closed_config(connect=[endpoint], listen=["tcp/127.0.0.1:0"]))
        self.zid = str(self.session.zid())
        self.name = name
        self.tokens = [self._token(f"@ros2_lv/0/{self.zid}/0/0/NN/%/%/{name}")]
        self.next_id = 1

    def _token(self, key: str):
        return self.session.liveliness().declare_token(key)

    def endpoint_token(self, kind: str, topic: str, dds: str, type_hash: str, qos: str) -> str:
        key = (
            f"@ros2_lv/0/{self.zid}/0/{self.next_id}/{kind}/%/%/{self.name}/{topic.replace('/', '%')}"
            f"/{dds}/{type_hash}/{qos}"
        )
        self.next_id += 1
        self.tokens.append(self._token(key))
        return key

    def close(self):
        for token in self.tokens:
            token.undeclare()
        self.session.close()


def video_frames(shared_data) -> list[np.ndarray]:
    cap = cv2.VideoCapture(str(shared_data / VIDEO))
    cap.set(cv2.CAP_PROP_POS_FRAMES, FIRST_FRAME)
    frames = [cap.read()[1] for _ in range(FRAMES)]
    cap.release()
    assert all(f is not None for f in frames)
    return frames


class FakeCamera(threading.Thread):
    """Publishes the frames as sensor_msgs/Image bgr8 every PERIOD_NS, stamped BASE_STAMP + k * PERIOD_NS."""

    def __init__(self, node: FakeNode, frames: list[np.ndarray]):
        super().__init__(daemon=True)
        self.node, self.frames, self.stop = node, frames, threading.Event()
        token = node.endpoint_token("MP", "/cam/image_raw", IMAGE_DDS, IMAGE_HASH, "2:2:1,5:,:,:,,")
        self.gid = xxhash.xxh3_128_intdigest(token.encode()).to_bytes(16, "little")
        self.pub = node.session.declare_publisher(f"0/cam/image_raw/{IMAGE_DDS}/{IMAGE_HASH}")
        self.sent = 0

    def run(self):
        T = TS.types
        while not self.stop.wait(PERIOD_NS / 1e9):
            k = self.sent
            img = self.frames[k % len(self.frames)]
            stamp = BASE_STAMP + k * PERIOD_NS
            header = T["std_msgs/msg/Header"](
                stamp=T["builtin_interfaces/msg/Time"](sec=stamp // 10**9, nanosec=stamp % 10**9),
                frame_id="cam_optical_frame",
            )
            msg = T["sensor_msgs/msg/Image"](
                header=header,
                height=img.shape[0],
                width=img.shape[1],
                encoding="bgr8",
                is_bigendian=0,
                step=img.shape[1] * 3,
                data=img.reshape(-1),
            )
            payload = bytes(TS.serialize_cdr(msg, "sensor_msgs/msg/Image"))
            attachment = struct.pack("<qqB", k + 1, time.time_ns(), 16) + self.gid
            self.sent += 1  # before the put: a fast receiver may look it up at once
            self.pub.put(payload, attachment=attachment)

    def frame_at(self, stamp: int) -> np.ndarray:
        k, rest = divmod(stamp - BASE_STAMP, PERIOD_NS)
        assert rest == 0 and 0 <= k < self.sent, stamp
        return self.frames[k % len(self.frames)]


class Received:
    """Samples of one key, in arrival order: (decoded message, attachment bytes)."""

    def __init__(self, session, key: str, typename: str):
        self.items: list[tuple[object, bytes]] = []
        self.typename = typename
        self.sub = session.declare_subscriber(key, self._on)

    def _on(self, sample):
        att = sample.attachment.to_bytes() if sample.attachment is not None else b""
        self.items.append((TS.deserialize_cdr(sample.payload.to_bytes(), self.typename), att))


def stamp_of(header) -> int:
    return header.stamp.sec * 10**9 + header.stamp.nanosec


def ros_header(stamp: int, frame_id: str):
    T = TS.types
    return T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=stamp // 10**9, nanosec=stamp % 10**9), frame_id=frame_id
    )


class FakeRGBDCamera(threading.Thread):
    """A realsense2_camera with align_depth on: every PERIOD_NS, a bgr8 Image on
    /camera/color/image_raw, a 16UC1 depth Image aligned to it (same stamp, same size) on
    /camera/aligned_depth_to_color/image_raw and a CameraInfo on /camera/color/camera_info, the
    frames rendered from ``scene`` (a services.sources.synthetic_rgbd.Scene, so its truth is known)."""

    TOPICS: ClassVar[dict] = {
        "image": ("/camera/color/image_raw", IMAGE_DDS, IMAGE_HASH, "sensor_msgs/msg/Image"),
        "depth": ("/camera/aligned_depth_to_color/image_raw", IMAGE_DDS, IMAGE_HASH, "sensor_msgs/msg/Image"),
        "info": ("/camera/color/camera_info", INFO_DDS, INFO_HASH, "sensor_msgs/msg/CameraInfo"),
    }

    def __init__(self, node: FakeNode, scene, frames: int = 3):
        super().__init__(daemon=True)
        self.node, self.stop, self.sent = node, threading.Event(), 0
        self.rendered = [scene.render(0.0, k)[:2] for k in range(frames)]
        self.intrinsics = scene.intrinsics
        self.pubs = {}
        for kind, (topic, dds, type_hash, _) in self.TOPICS.items():
            token = node.endpoint_token("MP", topic, dds, type_hash, "2:2:1,5:,:,:,,")
            gid = xxhash.xxh3_128_intdigest(token.encode()).to_bytes(16, "little")
            self.pubs[kind] = (node.session.declare_publisher(f"0/{topic.strip('/')}/{dds}/{type_hash}"), gid)

    def _put(self, kind: str, msg, seq: int) -> None:
        pub, gid = self.pubs[kind]
        payload = bytes(TS.serialize_cdr(msg, self.TOPICS[kind][3]))
        pub.put(payload, attachment=struct.pack("<qqB", seq, time.time_ns(), 16) + gid)

    def camera_info(self, stamp: int):
        i = self.intrinsics
        d = list(i.d) + [0.0] * (5 - len(i.d))
        k = [i.fx, 0, i.cx, 0, i.fy, i.cy, 0, 0, 1]
        p = [i.fx, 0, i.cx, 0, 0, i.fy, i.cy, 0, 0, 0, 1, 0]
        roi = TS.types["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        return TS.types["sensor_msgs/msg/CameraInfo"](
            header=ros_header(stamp, "camera_color_optical_frame"),
            height=i.height,
            width=i.width,
            distortion_model="plumb_bob",
            d=np.array(d, float),
            k=np.array(k, float),
            r=np.eye(3).reshape(-1),
            p=np.array(p, float),
            binning_x=0,
            binning_y=0,
            roi=roi,
        )

    def run(self):
        Image = TS.types["sensor_msgs/msg/Image"]
        while not self.stop.wait(PERIOD_NS / 1e9):
            k = self.sent
            colour, depth_mm = self.rendered[k % len(self.rendered)]
            stamp = BASE_STAMP + k * PERIOD_NS
            h, w = depth_mm.shape
            self.sent += 1
            # Depth first, as often on the wire: the source must pair it with the image that follows.
            self._put(
                "depth",
                Image(
                    header=ros_header(stamp, "camera_color_optical_frame"),
                    height=h,
                    width=w,
                    encoding="16UC1",
                    is_bigendian=0,
                    step=w * 2,
                    data=depth_mm.reshape(-1).view(np.uint8),
                ),
                k + 1,
            )
            self._put(
                "image",
                Image(
                    header=ros_header(stamp, "camera_color_optical_frame"),
                    height=h,
                    width=w,
                    encoding="bgr8",
                    is_bigendian=0,
                    step=w * 3,
                    data=colour.reshape(-1),
                ),
                k + 1,
            )
            self._put("info", self.camera_info(stamp), k + 1)


class PayloadCamera(threading.Thread):
    """A camera node that publishes on /cam/image_raw exactly the CDR payloads handed to
    ``send()``, as they are: malformed ones included (what a broken or hostile node sends)."""

    def __init__(self, node: FakeNode):
        super().__init__(daemon=True)
        self.node, self.stop, self.sent = node, threading.Event(), 0
        token = node.endpoint_token("MP", "/cam/image_raw", IMAGE_DDS, IMAGE_HASH, "2:2:1,5:,:,:,,")
        self.gid = xxhash.xxh3_128_intdigest(token.encode()).to_bytes(16, "little")
        self.pub = node.session.declare_publisher(f"0/cam/image_raw/{IMAGE_DDS}/{IMAGE_HASH}")

    def send(self, payload: bytes) -> None:
        self.sent += 1
        self.pub.put(payload, attachment=struct.pack("<qqB", self.sent, time.time_ns(), 16) + self.gid)

    def run(self):
        self.stop.wait()


def image_payload(img: np.ndarray, stamp: int = BASE_STAMP, **fields) -> bytes:
    """A sensor_msgs/Image bgr8 CDR payload of ``img``; ``fields`` override the Image's own
    (width, height, step, encoding, data...), well-formed CDR whatever their values."""
    T = TS.types
    values = {
        "header": ros_header(stamp, "cam_optical_frame"),
        "height": img.shape[0],
        "width": img.shape[1],
        "encoding": "bgr8",
        "is_bigendian": 0,
        "step": img.shape[1] * 3,
        "data": img.reshape(-1),
        **fields,
    }
    return bytes(TS.serialize_cdr(T["sensor_msgs/msg/Image"](**values), "sensor_msgs/msg/Image"))
