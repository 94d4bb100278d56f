"""Errors of the IQL trainer a user can cause (bad run directory, missing reward, bad flags)."""

from __future__ import annotations

from datatools.errors import DatasetError, InputError, OutputExistsError, RevindError


class RunError(RevindError):
    """A run directory is missing, malformed, or does not fit the dataset it is used with."""


class TrainingInputError(InputError):
    """The dataset cannot be trained on as asked (too few frames, no reward set, bad option)."""


__all__ = ["DatasetError", "OutputExistsError", "RunError", "TrainingInputError"]
