"""The fault-injection campaign, ``hil faults run`` (docs/design.md §5): one two-process
run per schedule entry, judged against the entry's expectation from the runs' typed
reports (:mod:`hil.core.reports`) and recordings, never from log text.

- :mod:`~hil.apps.campaign.runner`: running the entries (:func:`run_entry`,
  :func:`run_campaign`) and carrying out ``kill_process`` (:class:`Killer`);
- :mod:`~hil.apps.campaign.judge`: the verdict on one run (:func:`judge`);
- :mod:`~hil.apps.campaign.report`: the terminal table and the JSON/CSV files;
- :mod:`~hil.apps.campaign.cli`: the command line (see its docstring for what a row says).
"""

from hil.apps.campaign.cli import add_arguments, base_config, cmd_run, register
from hil.apps.campaign.judge import SAFE_WITHIN_CYCLES, Detection, EntryResult, judge
from hil.apps.campaign.report import format_table, write_tables
from hil.apps.campaign.runner import (
    CAMPAIGN_DEFAULTS,
    CampaignResult,
    Killer,
    WireWatch,
    run_campaign,
    run_entry,
)

__all__ = [
    "CAMPAIGN_DEFAULTS",
    "SAFE_WITHIN_CYCLES",
    "CampaignResult",
    "Detection",
    "EntryResult",
    "Killer",
    "WireWatch",
    "add_arguments",
    "base_config",
    "cmd_run",
    "format_table",
    "judge",
    "register",
    "run_campaign",
    "run_entry",
    "write_tables",
]
