"""Robot preset name -> plant. The preset file's ``kind`` picks the plant class."""

from __future__ import annotations

from collections.abc import Callable

from drive_emulator.plants.base import Plant
from hil.core.robots.presets import preset_kind


def _single_axes(name: str) -> Plant:
    from drive_emulator.plants.single_axis import SingleAxesPlant
    from hil.core.robots.single_axis import load_single_axes

    return SingleAxesPlant(load_single_axes(name))


def _hexapod(name: str) -> Plant:
    from drive_emulator.plants.hexapod import HexapodPlant
    from hil.core.robots.hexapod.params import load_hexapod_preset

    return HexapodPlant(load_hexapod_preset(name))


def _machine_tool(name: str) -> Plant:
    from drive_emulator.plants.machine_tool import MachineToolPlant
    from hil.core.robots.machine_tool_preset import load_machine_tool_run

    run = load_machine_tool_run(name)
    return MachineToolPlant(run.machine_tool, q0=run.q0)


def _lifting_axis(name: str) -> Plant:
    from drive_emulator.plants.machine_tool import LiftingAxisPlant
    from hil.core.robots.machine_tool_preset import load_machine_tool_run

    return LiftingAxisPlant(load_machine_tool_run(name).lifting_axis)


BUILDERS: dict[str, Callable[[str], Plant]] = {
    "single_axes": _single_axes,
    "hexapod": _hexapod,
    "machine_tool": _machine_tool,
    "lifting_axis": _lifting_axis,
}


def make_plant(name: str) -> Plant:
    kind = preset_kind(name)
    if kind not in BUILDERS:
        raise ValueError(
            f"robot {name!r}: preset kind {kind!r} has no plant; have {sorted(BUILDERS)}"
        )
    return BUILDERS[kind](name)
