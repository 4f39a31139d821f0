"""The one error type users see: a one-line message naming the file, the field and what was expected."""


class DeepterraError(Exception):
    """Bad input or configuration. The CLI prints it as one line and exits with code 2."""


class DataError(DeepterraError):
    """A data file cannot be used as given."""

    def __init__(self, path, problem: str):
        self.path = str(path)
        super().__init__(f"{self.path}: {problem}")


class DeepterraWarning(UserWarning):
    """Something the user should know before or while the work runs. The CLI prints it as one line."""


class DataWarning(DeepterraWarning):
    """Data used, but not all of it: what was left out and why."""
