"""Hexapod scenarios of docs/design.md §4 (path, duration, payload schedule) from a TOML preset.

``load_scenario("mistral_payload_480")`` returns a frozen :class:`Scenario`; the data
live in ``hil/presets/scenarios.toml`` (body geometry documented there as assumed).
This module is hil core: it imports neither the controller nor the drive side, so the
plant builder and the controller's reference builder read the same definition.
"""

from __future__ import annotations

import logging
import math
import tomllib
from dataclasses import dataclass, replace
from functools import cache
from typing import Any

import numpy as np

from hil.core.robots.hexapod.params import Body
from hil.presets import PRESET_DIR

log = logging.getLogger(__name__)

PRESET_FILE = PRESET_DIR / "scenarios.toml"
ROBOTS = ("mistral", "foehn")


@dataclass(frozen=True)
class PayloadBody:
    """A rigid body fixed to the platform (platform frame, SI units).

    ``com`` is the centre of mass (m), ``inertia`` the principal moments about it
    (kg·m²), axes along the platform axes.
    """

    name: str
    mass: float
    com: tuple[float, float, float]
    inertia: tuple[float, float, float]


@dataclass(frozen=True)
class PayloadPhase:
    """Bodies on the platform from time ``t`` (s) until the next phase."""

    t: float
    bodies: tuple[PayloadBody, ...]


@dataclass(frozen=True)
class Scenario:
    """One experiment: robot preset, path name, duration (s) and payload schedule."""

    name: str
    robot: str
    path: str
    duration: float
    description: str
    phases: tuple[PayloadPhase, ...] = ()

    def payloads_at(self, t: float) -> tuple[PayloadBody, ...]:
        """The bodies on the platform at time ``t`` (none before the first phase)."""
        current: tuple[PayloadBody, ...] = ()
        for ph in self.phases:
            if t >= ph.t:
                current = ph.bodies
        return current

    @property
    def switch_times(self) -> tuple[float, ...]:
        """Times (s) after 0 at which the payload changes."""
        return tuple(ph.t for ph in self.phases if ph.t > 0.0)

    def shortened(self, duration: float) -> Scenario:
        """The same scenario run for ``duration`` s, payload switch times scaled along.

        A 10 s run of the 60 s inertia-change scenario switches at 5 s instead of 30 s,
        so a shortened run still contains every phase.
        """
        if not 0.0 < duration <= self.duration:
            raise ValueError(
                f"shortened duration must be in (0, {self.duration}] s, got {duration}"
            )
        r = duration / self.duration
        phases = tuple(replace(ph, t=ph.t * r) for ph in self.phases)
        return replace(self, duration=duration, phases=phases)

    def repeated(self, passes: int) -> Scenario:
        """The scenario played ``passes`` times back to back: ``passes`` × its duration,
        the payload schedule restarting with each pass (phase times + k × duration on
        pass k), as the controller's reference repeats the path (run configuration
        field ``reference_repeats``, docs/design.md §4). ``passes`` = 1 is ``self``."""
        if passes < 1:
            raise ValueError(f"passes must be >= 1, got {passes}")
        if passes == 1:
            return self
        d = self.duration
        phases = tuple(replace(ph, t=ph.t + k * d) for k in range(passes) for ph in self.phases)
        return replace(self, duration=d * passes, phases=phases)


def passes_to_cover(pass_s: float, duration: float, repeats: int) -> int:
    """Passes of a ``pass_s`` s scenario a run of ``duration`` s plays: ``repeats`` as
    asked (the run configuration's ``reference_repeats``), or for 0 as many as cover the
    run (at least one)."""
    if repeats < 0:
        raise ValueError(f"repeats must be >= 0, got {repeats}")
    if not pass_s > 0.0:
        raise ValueError(f"pass duration must be positive, got {pass_s}")
    if repeats:
        return repeats
    return max(1, math.ceil(duration / pass_s - 1e-9))


def run_scenario(sc: Scenario, duration: float, repeats: int) -> Scenario:
    """What a run of ``duration`` s with ``reference_repeats`` = ``repeats`` plays of
    ``sc``; its duration is the controller reference's, min(duration, passes ×
    sc.duration), and the drive side takes its payload schedule.

    A run no longer than one pass plays it as every run always has, whatever
    ``repeats``: :meth:`Scenario.shortened` (the payload switches scaled into the run). A
    longer one plays its passes (:meth:`Scenario.repeated`), cut at the run's end, not
    scaled: the reference is not compressed either.
    """
    if duration <= sc.duration:
        return sc.shortened(duration) if duration < sc.duration else sc
    out = sc.repeated(passes_to_cover(sc.duration, duration, repeats))
    if duration >= out.duration:
        return out
    return replace(out, duration=duration, phases=tuple(p for p in out.phases if p.t < duration))


def to_body(p: PayloadBody) -> Body:
    """A scenario payload as the model's rigid body (principal moments on the diagonal)."""
    return Body(p.mass, np.asarray(p.com, dtype=float), np.diag(np.asarray(p.inertia, dtype=float)))


def base_robot(robot: str) -> str:
    """The robot whose scenarios ``robot`` runs: ``mistral_calibrated`` runs MISTRAL's."""
    return robot.removesuffix("_calibrated")


def resolve_scenario(robot: str, name: str) -> Scenario:
    """``name`` as given (``mistral_payload_480``) or short for the robot (``payload_480``)."""
    scenarios = _all()
    robot = base_robot(robot)
    for candidate in (name, f"{robot}_{name}"):
        if candidate in scenarios:
            sc = scenarios[candidate]
            if sc.robot != robot:
                raise ValueError(f"scenario {name!r} is for robot {sc.robot!r}, not {robot!r}")
            return sc
    known = ", ".join(n.removeprefix(f"{robot}_") for n in scenario_names(robot))
    raise ValueError(
        f"configuration field 'scenario' = {name!r} is not allowed for robot {robot!r}: "
        f"allowed: {known}"
    )


def _vec3(v: Any, what: str) -> tuple[float, float, float]:
    if not isinstance(v, list) or len(v) != 3:
        raise ValueError(f"{what} must be a list of 3 numbers, got {v!r}")
    return (float(v[0]), float(v[1]), float(v[2]))


def _parse(name: str, entry: dict[str, Any]) -> Scenario:
    robot = entry.get("robot")
    if robot not in ROBOTS:
        raise ValueError(f"scenario {name!r}: robot {robot!r} not in {ROBOTS}")
    duration = float(entry["duration"])
    if duration <= 0.0:
        raise ValueError(f"scenario {name!r}: duration must be positive, got {duration}")
    phases = []
    for i, ph in enumerate(entry.get("phases", [])):
        bodies = []
        for b in ph.get("bodies", []):
            mass = float(b["mass"])
            if mass <= 0.0:
                raise ValueError(f"scenario {name!r} phase {i}: body mass must be > 0, got {mass}")
            bodies.append(
                PayloadBody(
                    name=str(b["name"]),
                    mass=mass,
                    com=_vec3(b["com"], f"scenario {name!r} body com"),
                    inertia=_vec3(b["inertia"], f"scenario {name!r} body inertia"),
                )
            )
        phases.append(PayloadPhase(t=float(ph["t"]), bodies=tuple(bodies)))
    times = [p.t for p in phases]
    if times != sorted(times):
        raise ValueError(f"scenario {name!r}: phase times must increase, got {times}")
    return Scenario(
        name=name,
        robot=str(robot),
        path=str(entry["path"]),
        duration=duration,
        description=str(entry.get("description", "")),
        phases=tuple(phases),
    )


@cache
def _all() -> dict[str, Scenario]:
    with PRESET_FILE.open("rb") as f:
        data = tomllib.load(f)
    return {name: _parse(name, entry) for name, entry in data.items()}


def scenario_names(robot: str | None = None) -> list[str]:
    """All scenario names, or those of one robot."""
    return [n for n, s in _all().items() if robot is None or s.robot == robot]


def load_scenario(name: str) -> Scenario:
    """The scenario ``name``; raises ValueError listing the known names."""
    scenarios = _all()
    if name not in scenarios:
        raise ValueError(f"unknown scenario {name!r}; known: {', '.join(scenarios)}")
    return scenarios[name]
