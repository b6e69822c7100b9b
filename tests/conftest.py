"""Shared fixtures: a fresh loopback multicast bus spec per test, so tests never cross-talk."""

from __future__ import annotations

import random

import pytest

from hil.core.bus import BusSpec, fresh_multicast_group


@pytest.fixture
def udp_spec() -> BusSpec:
    rng = random.Random()
    return BusSpec("udp_multicast", fresh_multicast_group(rng), port=rng.randrange(40000, 60000))
