"""The monitor's tests need no tracker: its compile (the session fixture in tests/conftest.py)
is not theirs to wait for, nor to fail on."""

import pytest


@pytest.fixture(scope="session", autouse=True)
def compiled_tracker() -> None:
    """Nothing to compile for the monitor's parts."""
