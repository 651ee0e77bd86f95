"""The one exception type for mistakes a user can fix.

Commands turn a :class:`UserError` into one red line naming the input and the fix (exit
status 2); anything else is a bug and keeps its traceback. It subclasses ``ValueError``
so library callers that catch ``ValueError`` keep working.
"""

from __future__ import annotations


class UserError(ValueError):
    """Bad input, options or files: the message names the problem and the fix."""


def refused_write(path, err: OSError | None = None) -> UserError:
    """The one line for a write the user may not make: it names ``path`` (what they gave, not
    a temporary file beside it) and the fix."""
    from pathlib import Path

    where = Path(path).parent
    error = UserError(f"cannot write {path}: permission denied in {where}; choose an output path you can write to")
    if err is not None:
        error.__cause__ = err
    return error


def check_writable(tmp, path) -> None:
    """Create and remove ``tmp`` (the temporary file a writer will fill before renaming it over
    ``path``) to learn before any library opens it whether the folder takes files; a refusal is
    :func:`refused_write` naming ``path``."""
    import os

    try:
        with open(tmp, "wb"):
            pass
    except PermissionError as err:
        raise refused_write(path, err) from err
    os.unlink(tmp)
