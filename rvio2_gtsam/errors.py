"""The one exception type for bad input: it names the file, the line and the problem."""
from __future__ import annotations

from pathlib import Path


class DataError(Exception):
    """Bad input data. ``str(err)`` is one line: ``FILE[:LINE]: PROBLEM``.

    ``line`` is 1-based and counts every physical line of the file, header included, so
    that ``sed -n LINEp FILE`` shows the offending line.
    """

    def __init__(self, path: str | Path | None, problem: str, line: int | None = None):
        self.path = None if path is None else str(path)
        self.line = line
        self.problem = problem
        where = self.path if self.path is not None else "<input>"
        if line is not None:
            where = f"{where}:{line}"
        super().__init__(f"{where}: {problem}")

    def __reduce__(self):  # picklable: raised in a worker process, reported in the parent
        return DataError, (self.path, self.problem, self.line)


class UsageError(ValueError):
    """A bad option or argument (a value out of range, options that exclude each other, an effect a data
    set cannot hold): the command line prints ``str(err)`` as one line and exits with code 2. A
    ValueError, so that library callers that catch ValueError keep working; any other ValueError is a
    bug and is reported as an internal error."""


class DataWarning(UserWarning):
    """Input that is used but may not be what its author meant (a file that ends inside its last line: it may
    have been cut short). The command line prints it as one line, ``rvio2 CMD: warning: FILE:LINE: …``."""


def warn_data(path, problem: str, line: int | None = None) -> None:
    """Issue a :class:`DataWarning` worded like DataError: ``FILE[:LINE]: PROBLEM``."""
    import warnings

    where = str(path) + (f":{line}" if line is not None else "")
    warnings.warn(DataWarning(f"{where}: {problem}"), stacklevel=2)
