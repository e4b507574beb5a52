"""The one exception type for expected bad input.

Library code raises UserError (or a subclass) with a message that says what was
wrong and what to do; the CLI prints it as a single line, with no traceback.
"""


class UserError(Exception):
    """Bad input a user can fix: the message is shown as one line."""


class Terminated(Exception):
    """The process was asked to stop (SIGINT, SIGTERM) and has finished its clean-up (a drone landed,
    a dataset closed). The CLI prints the message as one line and exits 128 + the signal number."""

    def __init__(self, signal_name: str, message: str):
        super().__init__(message)
        self.signal_name = signal_name
        # What was done before the signal, for the command's summary (`fly`: its Session); None: nothing.
        self.done = None

    @property
    def exit_code(self) -> int:
        import signal

        return 128 + int(getattr(signal, self.signal_name, signal.SIGTERM))
