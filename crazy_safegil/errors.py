"""The one exception type for expected bad input.

Library code raises UserError (or a subclass) with a message that says what was
wrong and what to do; the CLI prints it as a single line, with no traceback.
"""


class UserError(Exception):
    """Bad input a user can fix: the message is shown as one line."""
