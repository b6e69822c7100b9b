"""The applications on top: the ``hil`` command and everything it orchestrates (runs,
studies, campaigns, the recorder, analysis). May import every layer; see docs/design.md §8."""
