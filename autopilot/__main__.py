"""``python -m autopilot``: the autopilot process (see :mod:`autopilot.process`)."""

import sys

from .process import main

sys.exit(main())
