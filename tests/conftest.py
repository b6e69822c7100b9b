"""Shared fixtures: a fresh loopback multicast bus spec per test (python-can's msgpack
``udp_multicast`` and the default ``hil_fast``), so tests never cross-talk."""

from __future__ import annotations

import random

import pytest

from hil.core.bus import BusSpec, fresh_multicast_group


@pytest.fixture
def udp_spec() -> BusSpec:
    rng = random.Random()
    return BusSpec("udp_multicast", fresh_multicast_group(rng), port=rng.randrange(40000, 60000))


@pytest.fixture
def fast_spec() -> BusSpec:
    rng = random.Random()
    return BusSpec("hil_fast", fresh_multicast_group(rng), port=rng.randrange(40000, 60000))
