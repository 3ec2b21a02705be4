"""The one exception type that carries every user-facing message of the master."""


class CosimError(RuntimeError):
    """A problem the user can act on: the message is one line and names what is wrong.

    ``instance``, ``time`` and ``status`` are set when an FMU failed during a run.
    """

    def __init__(self, message: str, instance: str | None = None, time: float | None = None,
                 status: str | None = None):
        super().__init__(message)
        self.instance = instance
        self.time = time
        self.status = status
