"""Exceptions raised by dmpkit.

Every error that bad input can cause is one of these, and its message names the
argument (or the file field) and what was wrong with it.
"""

__all__ = ["DmpkitError", "InvalidInputError", "ModelFormatError", "DmpkitWarning"]


class DmpkitError(Exception):
    """Base class of all dmpkit errors."""


class InvalidInputError(DmpkitError, ValueError):
    """An argument passed to dmpkit is invalid (shape, value, NaN, ...)."""


class ModelFormatError(DmpkitError, ValueError):
    """A model file or model dictionary is malformed or of another format version."""


class DmpkitWarning(UserWarning):
    """A warning about a result that is valid but probably not what the user wants."""
