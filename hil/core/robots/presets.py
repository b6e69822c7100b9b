"""Locating robot presets (TOML files under ``hil/presets``) and reading their kind; what
each kind means is in the registry ``hil.core.robots.kinds``."""

from __future__ import annotations

import tomllib
from pathlib import Path

from hil.core.robots.kinds import KINDS, kind_record
from hil.presets import PRESET_DIR

PRESETS = PRESET_DIR
ROBOT_KINDS = tuple(k.value for k in KINDS)  # the registry: hil.core.robots.kinds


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
    str(k): (r.default_controller, r.default_scenario) for k, r in KINDS.items()
}


def axis_count(name: str | Path) -> int:
    """Number of motors (drives) of robot ``name``."""
    data = tomllib.loads(preset_path(name).read_text())
    return kind_record(data.get("kind"), name).axes(data)


def k_alpha_of(name: str | Path) -> list[float] | None:
    """Motor angle per joint metre (rad/m) of each motor of robot ``name``; None if the
    preset kind does not define it here."""
    kind = preset_kind(name)
    if kind not in ROBOT_KINDS:
        return None
    record = kind_record(kind, name)
    return record.k_alpha(record.load(name))
