"""Errors meant for people.

`InputError` is anything the user can fix (a missing map, a corrupt file, a bad option):
the CLI prints its message and exits with code 2. Any other exception is a bug in
controlmat: exit code 1, with the traceback only under ``--debug``.
"""

from __future__ import annotations


class ControlmatError(Exception):
    """Base class of controlmat's own errors."""


class InputError(ControlmatError):
    """Bad input: a file, a folder or an option the user gave. Exit code 2."""
