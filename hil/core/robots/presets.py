"""Locating robot presets (TOML files under ``hil/presets``) and reading their kind."""

from __future__ import annotations

import tomllib
from pathlib import Path

from hil.presets import PRESET_DIR

PRESETS = PRESET_DIR
ROBOT_KINDS = ("single_axes", "hexapod", "machine_tool", "lifting_axis")


def preset_path(name: str | Path) -> Path:
    """The file of robot preset ``name`` (a name under hil/presets, or a path)."""
    path = Path(name)
    if path.suffix != ".toml":
        path = PRESETS / f"{name}.toml"
    if not path.exists():
        raise ValueError(
            f"robot {str(name)!r}: no preset {path}; known robots: {', '.join(known_robots())}"
        )
    return path


def preset_kind(name: str | Path) -> str:
    return str(tomllib.loads(preset_path(name).read_text()).get("kind", ""))


def known_robots() -> list[str]:
    out = []
    for p in sorted(PRESETS.glob("*.toml")):
        try:
            if tomllib.loads(p.read_text()).get("kind") in ROBOT_KINDS:
                out.append(p.stem)
        except tomllib.TOMLDecodeError:
            continue
    return out


DEFAULTS: dict[str, tuple[str, str]] = {  # kind -> (default controller, default scenario)
    "single_axes": ("pd", "demo"),
    "hexapod": ("afbsmc", "nominal"),
    "machine_tool": ("cascade", "trajectory1"),
    "lifting_axis": ("cascade", "lift"),
}


def axis_count(name: str | Path) -> int:
    """Number of motors (drives) of robot ``name``."""
    data = tomllib.loads(preset_path(name).read_text())
    kind = data.get("kind")
    if kind == "single_axes":
        return len(data.get("axis", []))
    counts = {"hexapod": 6, "machine_tool": 2, "lifting_axis": 1}
    if kind not in counts:
        raise ValueError(f"robot {str(name)!r}: kind {kind!r} is not one of {ROBOT_KINDS}")
    return counts[str(kind)]


def k_alpha_of(name: str | Path) -> list[float] | None:
    """Motor angle per joint metre (rad/m) of each motor of robot ``name``; None if the
    preset kind does not define it here."""
    kind = preset_kind(name)
    if kind == "single_axes":
        from hil.core.robots.single_axis import load_single_axes

        return [a.k_alpha for a in load_single_axes(name).axes]
    if kind == "hexapod":
        from hil.core.robots.hexapod.params import load_hexapod_preset

        return [load_hexapod_preset(name).k_alpha] * 6
    if kind in ("machine_tool", "lifting_axis"):
        from hil.core.robots.machine_tool_preset import load_machine_tool_run

        run = load_machine_tool_run(name)
        if kind == "lifting_axis":
            return [run.lifting_axis.n]
        return [run.machine_tool.n] * 2
    return None
