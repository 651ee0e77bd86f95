"""The one exception type for mistakes a user can fix.

Commands turn a :class:`UserError` into one red line naming the input and the fix (exit
status 2); anything else is a bug and keeps its traceback. It subclasses ``ValueError``
so library callers that catch ``ValueError`` keep working.
"""

from __future__ import annotations


class UserError(ValueError):
    """Bad input, options or files: the message names the problem and the fix."""
