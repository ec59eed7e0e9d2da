"""The one error type users catch.

Every problem with a user's input (a file that is not what it claims, values that
cannot be used, shapes that do not match) is raised as :class:`SplatrigError` with
the offending file named, so scripts can ``except SplatrigError`` and report it.
"""

from __future__ import annotations

import os


class SplatrigError(ValueError):
    """Bad input: names the file (when there is one) and the problem."""

    def __init__(self, problem: str, path: str | os.PathLike | None = None) -> None:
        self.path = None if path is None else os.fspath(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}" if self.path else problem)
