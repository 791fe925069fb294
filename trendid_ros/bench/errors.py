"""The benchmark's own error: a figure could not be measured (the message says why)."""

from __future__ import annotations


class BenchError(RuntimeError):
    """A benchmark could not run (node did not start, decisions rejected, ...)."""
