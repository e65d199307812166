"""The error a user sees: one line that names the input at fault, and a non-zero exit."""

import signal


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


def python_handles(handler) -> bool:
    """Whether a signal's handler, as ``signal.getsignal`` gives it, is one Python may replace:
    not a signal ignored by whoever started the process (SIG_IGN) and not one handled outside
    Python (None)."""
    return handler is not None and handler != signal.SIG_IGN
