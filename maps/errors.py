"""Errors raised for bad user input.

Every stage raises a subclass of :class:`InputError` when what the user gave it (a file, a
field of a scenario, a point) cannot be used. The command line turns these into a one-line
message and exit code 2; anything else is a bug and keeps its traceback.
"""


class InputError(ValueError):
    """Bad input from the user: the message names the file, field or point at fault."""


class ChartError(InputError):
    """The chart image (or its georeference) cannot be turned into an occupancy grid."""
