"""``python -m hil.apps.recorder``: run the recorder (:mod:`hil.apps.recorder.cli`)."""

import sys

from hil.apps.recorder.cli import main

if __name__ == "__main__":
    sys.exit(main())
