"""The ros2: camera source alone against the stand-in robot (a router like rmw_zenohd and a
camera node written from the documented format), as a client of the router and as a peer."""

from __future__ import annotations

import numpy as np
import pytest

from services.sources.source import open_source
from shared.procs import wait_for
from tests.ros2.robot_run import read_until, robot, subscribes_to_the_camera
from tests.ros2.stand_in import FakeCamera, video_frames


@pytest.mark.parametrize("mode", ["client", "peer"])
def test_source_reads_the_robot_camera(shared_data, mode):
    frames = video_frames(shared_data)[:5]
    with robot("fake_camera", lambda node: FakeCamera(node, frames)) as bot:
        source = open_source(f"ros2:/cam/image_raw?endpoint={bot.endpoint}&mode={mode}")
        try:
            assert source.info.kind == "ros2" and source.info.frame_count is None
            images = read_until(source, 3, keep=lambda img: (img, source.stamp_ns))
            assert len(images) == 3
            for img, stamp in images:
                assert np.array_equal(img, bot.camera.frame_at(stamp))
            assert images[0][1] < images[1][1] < images[2][1]  # each read is a newer image
            node = bot.nodes["fake_camera"]

            def tokens():
                replies = node.session.liveliness().get("@ros2_lv/0/**", timeout=2)
                found = [str(r.ok.key_expr).split("/") for r in replies if r.ok]
                return found if any(f[5] == "NN" and f[8] == "visionmesh_camera" for f in found) else None

            # Tokens travel apart from the data: under load they may arrive after the first images.
            fields = wait_for(tokens, 15, step=0.2)
            assert fields, "the source's node token never reached the robot"
            assert subscribes_to_the_camera(fields)
        finally:
            source.close()
