"""The project's exception hierarchy.

Every error raised on purpose by sbw-eval derives from :class:`SbwError`, so a
caller can catch the project's errors with one ``except`` clause.  Messages
name the parameter (or file and key) and the allowed range.
"""

from __future__ import annotations


class SbwError(Exception):
    """Base class of every error raised on purpose by sbw-eval."""


class ParameterError(SbwError, ValueError):
    """A parameter value is non-finite, of the wrong type or out of range.

    Parameters
    ----------
    field
        Name of the offending parameter, as the caller spelled it.
    message
        What is wrong and which values are allowed.
    """

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        self.message = message
        super().__init__(f"{field}: {message}")

    def __reduce__(self) -> tuple[type[ParameterError], tuple[str, str]]:
        """Pickle with both arguments (errors cross process boundaries in batches)."""
        return (type(self), (self.field, self.message))


class ConfigFileError(SbwError, ValueError):
    """A data or configuration file is missing, malformed or has bad content.

    Parameters
    ----------
    path
        The file concerned.
    message
        What is wrong, naming the key and the allowed values where it applies.
    """

    def __init__(self, path: str, message: str) -> None:
        self.path = path
        self.message = message
        super().__init__(f"{path}: {message}")

    def __reduce__(self) -> tuple[type[ConfigFileError], tuple[str, str]]:
        """Pickle with both arguments (errors cross process boundaries in batches)."""
        return (type(self), (self.path, self.message))


class RunTimeout(ParameterError):
    """A run took longer than its wall-time limit (``max_wall_s`` of its scenario or sweep).

    A :class:`ParameterError` on the field ``max_wall_s``: a retry cannot cure
    it, and the batch records the run as failed with ``end_reason`` ``timeout``.
    """


class SimulationError(SbwError, RuntimeError):
    """A simulation could not be carried out with the inputs given."""


class Interrupted(SbwError):
    """Work stopped by SIGINT or SIGTERM; what was finished is kept.

    Parameters
    ----------
    signum
        The signal that stopped it.
    message
        What was done and how to go on (e.g. rerun the same command to resume).

    Attributes
    ----------
    exit_status
        ``128 + signum``, the shell's status of a process ended by that signal.
    """

    def __init__(self, signum: int, message: str) -> None:
        self.signum = signum
        self.message = message
        self.exit_status = 128 + signum
        super().__init__(message)

    def __reduce__(self) -> tuple[type[Interrupted], tuple[int, str]]:
        """Pickle with both arguments."""
        return (type(self), (self.signum, self.message))


class ClusterLost(Interrupted):
    """A batch stopped because it lost its Ray cluster; what was finished is kept.

    Handled like a signal (one line, rerunning the same command resumes),
    with its own exit status.

    Parameters
    ----------
    message
        What was lost, what was done and how to go on.

    Attributes
    ----------
    exit_status
        3 (:data:`sbw_eval.batch.outcome.EXIT_CLUSTER_LOST`).
    """

    def __init__(self, message: str) -> None:
        super().__init__(0, message)
        self.exit_status = 3

    def __reduce__(self) -> tuple[type[ClusterLost], tuple[str]]:  # type: ignore[override]
        """Pickle with its argument."""
        return (type(self), (self.message,))
