"""Errors of the policy compiler: each names the file, layer or field at fault (CLI exit status 2)."""

from __future__ import annotations

from swarmform.spec.errors import InputError


class ExportError(InputError):
    """An export that cannot be made as asked."""


class ScaleOverflowError(ExportError):
    """A fixed-point scale that does not fit: an activation beyond the int16 range, a bias or
    accumulator that could overflow int32, a requantization multiplier out of range."""


class BudgetError(ExportError):
    """The model does not fit the target's flash or RAM budget."""


class OutputFolderError(ExportError):
    """The output folder already holds a different model (refused unless --force)."""


class ArtefactError(InputError):
    """An export folder that verify cannot read (missing or inconsistent files)."""
