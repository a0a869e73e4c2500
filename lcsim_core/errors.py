"""Error types raised at the edges (files, user input). Each names the file, line or field."""
from __future__ import annotations


class LcsimError(Exception):
    """Base class for errors the tool reports to the user as one clear line."""


class InputError(LcsimError, ValueError):
    """Bad user input: a file, a field or an option. The message names where and what was expected."""

    def __init__(self, message: str, *, source: str | None = None, line: int | None = None,
                 field: str | None = None):
        where = []
        if source:
            where.append(str(source))
        if line is not None:
            where.append(f"line {line}")
        if field:
            where.append(f"field '{field}'")
        self.source, self.line, self.field = source, line, field
        self.bare_message = message
        super().__init__((": ".join([", ".join(where), message]) if where else message))


class InternalError(RuntimeError):
    """An internal contract check failed: a bug in lcsim, not the user's input.

    Raised where the core's own invariants break (a wrong shape passed between modules, a state that
    cannot happen). The command line reports it as a bug, with the traceback behind ``--debug``, never as
    a bad-input line; :class:`InputError` is only for bad input at the edges (files, options, fields).
    """
