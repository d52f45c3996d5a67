"""qpsil SIL middleware: the ground floor.

The UDP/MAVLink link, the message, channel and log formats, the JSBSim
wrapper, and the flight, logger and supervisor processes. Nothing here
imports ``autopilot``, ``sysid``, ``tuner`` or ``qpsil``.
"""

__version__ = "0.1.0"
