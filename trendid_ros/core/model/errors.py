"""Errors of the model package: bad configuration, bad input, unusable checkpoint files."""

from __future__ import annotations


class ModelError(Exception):
    """Base class of the model package's errors."""


class ModelConfigError(ModelError, ValueError):
    """A model, training or estimation option is out of range or of the wrong type."""


class ModelInputError(ModelError, ValueError):
    """An array handed to the model has the wrong shape or non-finite values."""


class CheckpointError(ModelError):
    """A checkpoint file is missing, damaged, hostile, or not a trendid_ros model."""


class TrendDivergedError(ModelError):
    """A Trend update diverged (non-finite posterior or exploding loss) and was rolled back."""
