"""The project's documented errors.

Every problem with what a user hands us (a file, an option, a model) is an :class:`InputError`
that names the thing and the problem in one line; the CLI turns it into exit code 2.
"""

from __future__ import annotations

from pathlib import Path


class SpdposeError(Exception):
    """Base class of all errors spdpose raises on purpose."""


class InputError(SpdposeError, ValueError):
    """Bad input: a file or value that cannot be used, with the reason.

    Args:
        source: the file path (or option name) the problem is in; may be None.
        problem: what is wrong, as a short phrase.
    """

    def __init__(self, source: str | Path | None, problem: str):
        self.source = None if source is None else str(source)
        self.problem = problem
        super().__init__(f"{self.source}: {problem}" if self.source else problem)

    def __reduce__(self):
        # Worker processes (scene cutting, batch jobs) send errors back pickled; the default
        # reduction would call __init__ with the formatted message alone.
        return (type(self), (self.source, self.problem))
