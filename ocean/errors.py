"""The one error a bad data file gives.

A :class:`DataFileError` is a :class:`maps.errors.InputError`: the command line turns it into
one line (``error: forecast FILE: ...``) and exit code 2, like every other bad input.
"""

from maps.errors import InputError


class DataFileError(InputError):
    """A current forecast or bathymetry file that cannot be used; the message names the file
    and the problem."""
