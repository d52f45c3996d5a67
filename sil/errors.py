"""Error hierarchy of qpsil's ground floor.

``QpsilError`` is the root of every error qpsil raises on purpose; each
package subclasses it (``SilError`` here, ``AutopilotError`` in
``autopilot.errors`` and so on). The command line prints ``str(err)`` as a
single line for any ``QpsilError`` and a traceback for anything else, so the
message must say what was wrong and where.
"""


class QpsilError(Exception):
    """Root of all deliberate qpsil errors."""


class SilError(QpsilError):
    """An error in the SIL middleware (link, FDM, logger, supervisor)."""


class LinkError(SilError, OSError):
    """A UDP/MAVLink link could not be set up or used."""


class LinkTimeout(SilError, TimeoutError):
    """A peer stayed silent past the configured wait."""


class ConfigError(SilError, ValueError):
    """A configuration value or file is invalid (names the key and file).

    ``key``, when set, is the configuration key at fault (``height_m``), so
    a reader of a file can point at its line.
    """

    def __init__(self, message: str = "", *, key: str | None = None) -> None:
        super().__init__(message)
        self.key = key


class ModelError(SilError, RuntimeError):
    """The JSBSim aircraft model failed to load or initialise."""


class PhysicsDiverged(SilError, FloatingPointError):
    """The physics produced a NaN or impossible state."""


class LogError(SilError, OSError):
    """An MCAP log is missing, corrupt or truncated."""
