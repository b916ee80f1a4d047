"""Typed errors raised by electroloc's library code.

Library code never imports click and never exits: it raises one of these.
The command-line edge (:mod:`electroloc.cli`) turns any
:class:`ElectrolocError` into a one-line message and exit status 2.
"""

from __future__ import annotations


class ElectrolocError(Exception):
    """Base class of every error electroloc raises on purpose."""


class ScenarioError(ValueError, ElectrolocError):
    """A scenario file is malformed or holds an invalid value.

    Parameters
    ----------
    file : str or None
        The scenario file the problem was found in.
    key : str or None
        Dotted key path inside the file, e.g. ``observers[0].P0``.
    reason : str
        What is wrong, in a few words.
    """

    def __init__(self, file: str | None, key: str | None, reason: str):
        self.file = None if file is None else str(file)
        self.key = key
        self.reason = reason
        super().__init__(str(self))

    def __str__(self) -> str:
        where = self.file or "<scenario>"
        if self.key:
            return f"{where}: {self.key}: {self.reason}"
        return f"{where}: {self.reason}"


class ParameterError(ValueError, ElectrolocError):
    """A physical parameter given to a sensor model is missing or non-physical."""


class PluginError(LookupError, ElectrolocError):
    """A plugin could not be found, or failed to load."""


class DomainError(ValueError, ElectrolocError):
    """A state left the sensor model's validity domain (a sphere at the wall)."""


class OutputError(ElectrolocError):
    """An output folder cannot be written as asked (e.g. exists, no ``--force``)."""
