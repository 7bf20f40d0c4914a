"""The one exception type for bad user input.

The command line turns an :class:`InputError` into one line on stderr and exit
code 2. Unexpected errors are not wrapped: they keep their traceback.
"""

from __future__ import annotations

__all__ = ["InputError", "ConvergenceError"]


class InputError(ValueError):
    """Bad user input: a file, column, row or parameter that breaks a rule.

    The message names the file, column or parameter, the value seen and what
    was expected, e.g. ``"run1.csv: column 'q[0]' row 17: 'abc' is not a number"``.
    """


class ConvergenceError(RuntimeError):
    """An estimator did not converge; reported instead of a number."""
