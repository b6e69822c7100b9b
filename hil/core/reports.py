"""Typed records that cross process boundaries: what a run's processes report to the
application that started them (docs/design.md §10).

Each side writes its end-of-run report as JSON from these dataclasses, and ``hil run``,
the study, the campaign and the LPE study read them back into the same dataclasses:
nothing is judged by parsing log text. Enumerations are ``str`` enums, so the JSON keeps
the readable names.
"""

from __future__ import annotations

from enum import StrEnum


class TripKind(StrEnum):
    """Why the controller fault-stopped a run (docs/design.md §5)."""

    FOLLOWING_ERROR = "following_error"
    NON_FINITE = "non_finite"
    DRIVE_FAULT = "drive_fault"
    TORQUE_SATURATION = "torque_saturation"
    NO_REPLY = "no_reply"
    DEADLINE = "deadline"
