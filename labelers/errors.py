"""Errors raised by the labelers, reward specs and their commands.

All subclass :mod:`datatools.errors`, so the command line prints them as one line (file, field, hint).
"""

from __future__ import annotations

from datatools.errors import DatasetError, InputError


class LabelInputError(InputError):
    """A label file (CSV, Label Studio JSON) or a frame selection is malformed."""


class LabelSetError(DatasetError):
    """A label or reward set is missing, stale, or cannot be used as asked."""


class RewardSpecError(InputError):
    """A reward spec does not parse, names unknown labels, leaves NaN unfilled, or allows k(s) <= 0."""


class ClassifierError(DatasetError):
    """The classifier cannot be trained on the labels given (too few, one class only, ...)."""
