"""The error a user sees: one line that names the input at fault, and a non-zero exit."""


class SpotError(Exception):
    """A problem with the user's input (a file, an id, a flag). The CLI prints it as one line."""


class DatasetError(SpotError):
    """A dataset file or id that cannot be used: missing, malformed or inconsistent."""


class RunBusy(SpotError):
    """A run directory another process is training (its ``train.lock`` is held)."""


class Stopped(KeyboardInterrupt):
    """SIGTERM, as the CLI turns it into an exception: the command stops as on Ctrl-C
    (cleanly, each run checkpointed where it was) and exits with 128 + the signal's number."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum

    @classmethod
    def handler(cls, signum: int, frame) -> None:
        """The SIGTERM handler of the CLI and of the process executor's workers."""
        raise cls(signum)
