"""Errors of the autopilot package."""

from sil.errors import QpsilError


class AutopilotError(QpsilError):
    """An error in the autopilot (configuration, parameters, commands)."""


class ParamError(AutopilotError, ValueError):
    """A parameter write or parameter file was rejected (names which and why)."""
