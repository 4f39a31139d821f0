"""The one error type users see: a one-line message naming the file, the field and what was expected.

Below the command line a message names the parameter it is about (``models: unknown cnn1``), and says which
(``parameter="models"``); the CLI shows that name as its option (``--models: unknown cnn1``)."""

from __future__ import annotations


class DeepterraError(Exception):
    """Bad input or configuration. The CLI prints it as one line and exits with code 2."""

    def __init__(self, message: str, parameter: str | None = None):
        super().__init__(message)
        self.parameter = parameter


class DataError(DeepterraError):
    """A data file cannot be used as given."""

    def __init__(self, path, problem: str):
        self.path = str(path)
        super().__init__(f"{self.path}: {problem}")


class DeepterraWarning(UserWarning):
    """Something the user should know before or while the work runs. The CLI prints it as one line."""

    def __init__(self, message: str, parameter: str | None = None):
        super().__init__(message)
        self.parameter = parameter


class DataWarning(DeepterraWarning):
    """Data used, but not all of it: what was left out and why."""
