"""Errors of bag reading and writing: each names the bag and the problem."""

from __future__ import annotations


class BagError(Exception):
    """A bag could not be read or written."""


class BagNotFoundError(BagError):
    """No bag at the given path."""


class BagDamagedError(BagError):
    """The bag's files are truncated, corrupt, or not a rosbag2 MCAP bag."""


class BagFormatError(BagError):
    """The bag is intact but in a form this package cannot use (serialisation, storage, ROS 1)."""


class BagTopicError(BagError):
    """A required topic is missing, or carries an unexpected message type."""


class BagMessageError(BagError):
    """A message cannot be converted (image encoding, size, or metadata content)."""


class BagExistsError(BagError):
    """The output bag exists already; bags are never overwritten."""
