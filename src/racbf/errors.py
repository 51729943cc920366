"""The one exception type for bad user input (files, options, configs).

The CLI turns a :class:`RacbfError` into a single line on stderr and exit status 1,
without a traceback. Library callers can catch it like any ``ValueError``.
"""


class RacbfError(ValueError):
    """Bad input: the message names the file (and row/column) and what is wrong."""
