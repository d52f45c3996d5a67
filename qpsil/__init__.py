"""qpsil: the command line and the end-to-end autotune pipeline (top floor)."""

__version__ = "0.1.0"
