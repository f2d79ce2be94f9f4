"""The one exception type of :mod:`pointgrasp.synth`."""

from __future__ import annotations

__all__ = ["SynthError"]


class SynthError(ValueError):
    """Bad input to the synthetic-data generator: a missing or implausible
    mesh, an unknown object name, impossible scene parameters, or an output
    folder that cannot be written. The message names the file or argument."""
