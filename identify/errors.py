"""The one exception type that the command line turns into a one-line error."""


class RecordingError(ValueError):
    """Input that cannot be used, with a message naming the file and the problem.

    The CLI prints ``str(err)`` on one line and exits with status 2, so the
    message must say which file, column, key or value is wrong and what was
    expected.
    """

    def __init__(self, source, problem):
        self.source = str(source)
        self.problem = problem
        super().__init__(f"{self.source}: {problem}")
