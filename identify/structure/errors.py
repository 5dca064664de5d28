"""The structural modules' bad-input error: the CLI prints it on one line
and exits with status 2, like every other ``identify`` input error."""

from ..errors import RecordingError


class ModelError(RecordingError):
    """A substructure, assembly file or matrix that cannot be used.

    ``source`` names the file or substructure, ``problem`` says what is
    wrong and what was expected.
    """
