"""The few exception types scenelabel raises for a user's mistakes.

Every error a user can cause (a broken file, a bad argument, a foreign model) is a
:class:`ScenelabelError`; the CLI prints its message on one line and exits with code 2.
Anything else escaping the library is a bug.
"""


class ScenelabelError(Exception):
    """Base class of every error caused by a user's input."""


class FormatError(ScenelabelError, ValueError):
    """A file is malformed: wrong header, truncated data, unknown type.

    The message names the file and says what was wrong and what was expected.
    """

    def __init__(self, path, problem: str):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


class ModelFileError(ScenelabelError):
    """A saved model is foreign, of another kind or version, or corrupt."""


class InvalidInputError(ScenelabelError, ValueError):
    """An argument or an in-memory input is invalid (empty cloud, NaN coordinates, bad size)."""
