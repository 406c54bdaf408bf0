"""The errors fesrun raises for people, as opposed to bugs.

The CLI catches :class:`FesrunError` only: exit code 2 for bad input (:class:`InputError` and its
subclasses), 1 for a run that failed or was stopped. Anything else is a bug and shows its traceback.
"""


class FesrunError(Exception):
    """Base of every error fesrun reports to its user."""

    exit_code = 1


class InputError(FesrunError, ValueError):
    """A file, option or value that fails validation; nothing has been stimulated."""

    exit_code = 2


class InputFileError(InputError):
    """A YAML file that fails validation; the message reads ``file:line: what is wrong``."""

    def __init__(self, path: str, line: int | None, message: str):
        self.path, self.line, self.detail = str(path), line, message
        where = f"{path}:{line}" if line is not None else f"{path}"
        super().__init__(f"{where}: {message}")


class ProtocolFileError(InputFileError):
    """A protocol file that fails validation."""


class SubjectFileError(InputFileError):
    """A subject or plant file that fails validation."""


class RigConfigError(InputFileError):
    """A rig configuration file that fails validation."""


class SafetyLimitError(FesrunError):
    """A stimulation command the rig refused (not a number, or a limit that can't be met)."""


class DeviceError(FesrunError, OSError):
    """A device (or the simulator standing in for it) failed during a run."""


class DeadlineError(FesrunError):
    """The control loop missed its sample deadline too many times in a row."""


class FitError(FesrunError):
    """A fit could not produce parameters from the recorded data."""


class RunAborted(FesrunError):
    """A run stopped before its end (Ctrl-C, a device fault, a failed fit); its data are kept."""

    def __init__(self, message: str, results_path: str | None = None):
        self.results_path = results_path
        super().__init__(message)
