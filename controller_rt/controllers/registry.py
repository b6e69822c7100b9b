"""Controllers by name, with the published gains of hil/presets/controllers.toml.

``make_controller("afbsmc", model, 0.0005)`` builds the AFbSMC of docs/design.md §3 with its
published gains; keyword overrides replace single preset values (for studies and
tests) and unknown names or parameters raise a ValueError listing what is allowed.
The model is the nominal ``HexapodModel`` (or a ready :class:`NominalModel`); a model
with payloads is refused, because payloads are what the controllers must not know.
"""

from __future__ import annotations

import inspect
import logging
import tomllib
from functools import cache
from typing import Any

from controller_rt.controllers.afbsmc import AFbSMC
from controller_rt.controllers.common import NominalModel, ReferenceController
from controller_rt.controllers.ffmrac import FFMRAC
from controller_rt.controllers.ffpd import FFPD
from controller_rt.controllers.ffsmc import FFSMC
from controller_rt.controllers.mrac import MRAC
from controller_rt.controllers.smc import SMC
from hil.presets import PRESET_DIR

log = logging.getLogger(__name__)

PRESET_FILE = PRESET_DIR / "controllers.toml"

CLASSES: dict[str, type[ReferenceController]] = {
    "SMC": SMC,
    "FFSMC": FFSMC,
    "AFbSMC": AFbSMC,
    "MRAC": MRAC,
    "FFMRAC": FFMRAC,
    "FFPD": FFPD,
}


@cache
def _presets() -> dict[str, dict[str, Any]]:
    with PRESET_FILE.open("rb") as f:
        data = tomllib.load(f)
    for name, entry in data.items():
        if entry.get("class") not in CLASSES:
            raise ValueError(
                f"{PRESET_FILE}: preset {name!r} has class {entry.get('class')!r}; "
                f"allowed: {', '.join(CLASSES)}"
            )
    return data


def controller_names() -> list[str]:
    """The preset names ``make_controller`` accepts."""
    return list(_presets())


def controller_preset(name: str) -> dict[str, Any]:
    """A copy of the preset ``name`` (class name and parameters)."""
    presets = _presets()
    if name not in presets:
        raise ValueError(f"unknown controller {name!r}; allowed: {', '.join(presets)}")
    return dict(presets[name])


def make_controller(
    name: str,
    model: Any,
    period: float,
    *,
    velocity_measurement: str = "difference",
    **overrides: Any,
) -> ReferenceController:
    """Build controller ``name`` with its published gains, ``overrides`` replacing some.

    Args:
        name: a preset name (``controller_names()``).
        model: the nominal ``HexapodModel`` or a :class:`NominalModel`.
        period: servo period T (s); the adaptive laws integrate with it.
        velocity_measurement: what the measured velocity will be
            (:data:`~controller_rt.controllers.base.VELOCITY_MEASUREMENTS`): the drive's
            count difference (default, the wire) or the true rate (``"instant"``).
        **overrides: preset parameters to replace (``phi_friction`` included).
    """
    params = controller_preset(name)
    cls = CLASSES[params.pop("class")]
    allowed = set(params)
    bad = sorted(set(overrides) - allowed)
    if bad:
        raise ValueError(
            f"unknown parameter(s) {bad} for controller {name!r}; allowed: {sorted(allowed)}"
        )
    params.update(overrides)
    phi_friction = float(params.pop("phi_friction"))
    if isinstance(model, NominalModel):
        nominal = model
        if abs(nominal.phi_friction - phi_friction) > 0.0 and "phi_friction" in overrides:
            nominal = NominalModel(model.model, phi_friction)
    else:
        nominal = NominalModel(model, phi_friction)
    sig = inspect.signature(cls.__init__)
    missing = [
        p
        for p in list(sig.parameters)[3:]
        if p not in params and sig.parameters[p].default is inspect.Parameter.empty
    ]
    if missing:
        raise ValueError(f"preset {name!r} lacks parameter(s) {missing} of {cls.__name__}")
    ctrl = cls(nominal, period, **params)
    ctrl.velocity_measurement = velocity_measurement
    log.debug("built controller %s (%s) with %s", name, cls.__name__, params)
    return ctrl
