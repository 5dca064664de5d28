"""The error every ``rigctl`` command raises for a problem the user can fix.

It lives apart from :mod:`rigctl.cli` so that command modules need not
import the command line that imports them.
"""


class UsageError(Exception):
    """A problem the user can fix: printed as one line, exit status 2."""
