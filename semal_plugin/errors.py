"""The one exception type for bad user input.

The CLI turns an ``InputError`` into one printed sentence and exit status 2, without a traceback.
Raise it with a message that names the file and the problem.
"""


class InputError(Exception):
    """Bad input from the user: a missing or malformed file, an impossible option."""
