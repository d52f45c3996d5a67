"""``python -m autopilot``: the autopilot process (see :mod:`autopilot.process`)."""

import signal
import sys

from .process import main

code = main(restore_signals=False)
# The interpreter's shutdown puts Python-level handlers back to the default,
# and a SIGTERM then (the supervisor's, say) would end the process as -15
# instead of the exit code decided: the process is leaving anyway, ignore it.
for _sig in (signal.SIGTERM, signal.SIGINT):
    signal.signal(_sig, signal.SIG_IGN)
sys.exit(code)
