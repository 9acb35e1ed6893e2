"""The one user-facing exception type (DESIGN.md, "Errors")."""

from __future__ import annotations

import os


class CaalError(Exception):
    """A user-facing failure: which file (if any) and why.

    The CLI prints ``str(err)`` as one line and exits with code 2.

    Parameters
    ----------
    reason : str
        What is wrong, in words a user can act on.
    path : str or os.PathLike, optional
        The file or folder the failure is about.
    """

    def __init__(self, reason: str, path: str | os.PathLike | None = None):
        self.reason = str(reason)
        self.path = None if path is None else os.fspath(path)
        super().__init__(self.__str__())

    def __str__(self) -> str:
        return f"{self.path}: {self.reason}" if self.path else self.reason
