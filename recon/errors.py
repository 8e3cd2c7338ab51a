"""The one error type the command-line tools turn into a clear message and a non-zero exit."""
from __future__ import annotations

from pathlib import Path


class InputError(ValueError):
    """Bad input from a file: says which file and what is wrong with it.

    ``str(err)`` reads ``"<path>: <problem>"`` so that a user knows where to look.
    """

    def __init__(self, path: str | Path | None, problem: str):
        self.path = None if path is None else Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}" if self.path is not None else problem)

    def __reduce__(self):
        # picklable as itself (a batch task's error crosses from a Ray worker to the driver)
        return (InputError, (self.path, self.problem))
