"""The error a user sees: one line that names the input at fault, and a non-zero exit."""


class SpotError(Exception):
    """A problem with the user's input (a file, an id, a flag). The CLI prints it as one line."""


class DatasetError(SpotError):
    """A dataset file or id that cannot be used: missing, malformed or inconsistent."""


class RunBusy(SpotError):
    """A run directory another process is training (its ``train.lock`` is held)."""
