"""Errors of the synthetic world; each is a :class:`datatools.errors.RevindError` the CLI prints as one line."""

from __future__ import annotations

from datatools.errors import DatasetError, InputError, OutputExistsError


class SynthInputError(InputError):
    """A synth option or argument is invalid (image size, preset, reward spec, pose outside the world)."""


class SynthWorldError(DatasetError):
    """A saved world or synth output directory is missing or malformed."""


class SynthFormatError(SynthWorldError):
    """A synth manifest (synth.json) of another format or of a version this code does not read."""


__all__ = ["OutputExistsError", "SynthFormatError", "SynthInputError", "SynthWorldError"]
