"""How a recording marks visionmesh's exact channels (a Frame, DepthFrame or CameraInfo as it
was on the wire), as the recorder writes them (services/recorder/convert.py).

Defined here, below the recorder in the layers (tests/unit/test_layers.py), so that reading a
recording needs nothing of the recorder; tests/camera/test_exact_channels.py checks that the
recorder writes the same values.
"""

EXACT_ENCODING = "msgpack"
"""The MCAP message encoding of an exact channel."""
META_SCHEMA = "visionmesh.schema"
"""Channel metadata key: the message's schema name, e.g. ``visionmesh.Frame/1``."""
