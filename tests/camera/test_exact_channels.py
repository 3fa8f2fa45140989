"""The recording source's idea of an exact channel (services/sources/exact.py) is what the
recorder writes (services/recorder/convert.py): the sources sit below the recorder and keep
their own copy of the two values."""

from services.recorder import convert
from services.sources import exact


def test_the_sources_read_the_channels_the_recorder_writes():
    assert (exact.EXACT_ENCODING, exact.META_SCHEMA) == (convert.EXACT_ENCODING, convert.META_SCHEMA)
