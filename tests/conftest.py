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


@pytest.fixture(scope="session", autouse=True)
def _compiled_plant_cached() -> None:
    """Compile the numba plant into the disk cache once per session, before any test
    starts a drive emulator process that would otherwise compile it during its master's
    boot-up wait."""
    from drive_emulator.plants.registry import warm_compiled

    warm_compiled("mistral")
