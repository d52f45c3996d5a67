"""Errors of the sysid package."""

from sil.errors import QpsilError


class SysidError(QpsilError):
    """A system-identification input or model is unusable (names what and where)."""
