"""Preset data files (TOML): robots, controllers, scenarios, the fault campaign.

:data:`PRESET_DIR` is the one place that says where they are; every loader joins its file
name to it. Data only, no code: both sides and the applications may read it.
"""

from pathlib import Path

PRESET_DIR = Path(__file__).resolve().parent
