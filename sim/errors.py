"""Errors of the simulator: bad input a user can fix (unknown scene, bad URI)."""


class SimError(ValueError):
    """Expected bad input to the simulator; the message is one line for the user."""
