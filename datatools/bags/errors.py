"""Errors of the bag converter; each prints as one line (file, field, what to do)."""

from __future__ import annotations

from datatools.errors import InputError


class BagError(InputError):
    """A bag, MCAP file or rosbag2 folder cannot be read, or its content is unusable."""


class TopicError(BagError):
    """A topic is missing, ambiguous or of a message type the converter does not know."""


class SyncError(BagError):
    """Stamps or images that cannot be synchronised (out of order, changing image size)."""
