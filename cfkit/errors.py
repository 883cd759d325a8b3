"""User-facing errors.

Every failure a user can cause or fix (bad input, a missing file, a link that does not answer) is a
`CfkitError` subclass whose one-line message names what is wrong. The CLI prints that line and exits
with the class's `exit_code`; anything else is a bug and keeps its traceback.

The exit code says who acts next, one rule for every class (`tests/test_errors.py` holds each to it):

- 2: fix your input or setup, then run the same command again. A bad option, recipe, calibration or file
  (`ConfigError`, `InputError`), an output in the way or not writable (`OutputExists`, `OutputError`), a device
  that does not answer or refuses the connection, or no camera frame within the deadline (`LinkTimeout`), a
  drone that will not fly: locked, crashed, battery low, off the floor (`DroneRefused`); a missing tool
  (`cfkit.viz.RerunMissing`, `cfkit.learn.tracking.MlflowMissing`, `cfkit.deploy.ccore.BuildError`), an MLflow
  store that cannot be opened (`cfkit.learn.tracking.TrackingError`), or a blob the C core refuses (`CoreError`).
- 1: the run began and failed: a link lost while it ran (`LinkLost`), a flight that landed before its end
  (`FlightAborted`), a result that does not check out (`cfkit.deploy.onnx_export.OnnxMismatch`), a viewer server
  that stopped (`cfkit.viz.server.ViewerServerError`). Its outputs say how far it got.
- 130: Ctrl-C (`Interrupted`).
"""

from __future__ import annotations

from pathlib import Path


class CfkitError(Exception):
    """Base class of the errors cfkit reports to users as one line; each subclass sets its `exit_code` (above)."""

    exit_code = 1

    def __reduce__(self):
        # Pickle by message and attributes, whatever the subclass's __init__ takes, so that an error raised in a
        # worker process (multiprocessing) reaches the parent as itself; the default pickling calls
        # __init__(message) and fails for InputError and the others.
        return _restore_error, (type(self), str(self), self.__dict__)


def _restore_error(cls: type[CfkitError], message: str, state: dict) -> CfkitError:
    error = cls.__new__(cls)
    Exception.__init__(error, message)
    error.__dict__.update(state)
    return error


class ConfigError(CfkitError):
    """An option, a recipe or a configuration value is invalid."""

    exit_code = 2


class InputError(CfkitError):
    """An input file or directory is missing, unreadable or not what it should be."""

    exit_code = 2

    def __init__(self, path: str | Path, problem: str):
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


class OutputExists(CfkitError):
    """The output path exists and the command was not told to overwrite it."""

    exit_code = 2

    def __init__(self, path: str | Path, hint: str = "pass --force to overwrite"):
        self.path = Path(path)
        super().__init__(f"{self.path} already exists ({hint})")


class OutputError(CfkitError):
    """The output path cannot be written."""

    exit_code = 2

    def __init__(self, path: str | Path, problem: str):
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"cannot write {self.path}: {problem}")


class Interrupted(CfkitError):
    """The user pressed Ctrl-C and the command stopped cleanly."""

    exit_code = 130


class LinkTimeout(CfkitError):
    """A device (drone, camera, motion capture) did not answer in time, or refused the connection."""

    exit_code = 2

    def __init__(self, what: str, uri: str, timeout_s: float, hint: str = ""):
        self.what = what
        self.uri = uri
        self.timeout_s = timeout_s
        self.hint = hint
        super().__init__(f"{what} at {uri} did not answer within {timeout_s:g} s{f' ({hint})' if hint else ''}")


class LinkLost(CfkitError):
    """A link that was working stopped (radio out of range, server gone, cable pulled)."""

    exit_code = 1

    def __init__(self, what: str, uri: str, reason: str = ""):
        self.what = what
        self.uri = uri
        self.reason = reason
        super().__init__(f"lost the link to {what} at {uri}{f': {reason}' if reason else ''}")


class DroneRefused(CfkitError):
    """A drone answered but refused a command (arming while locked, taking off while crashed, ...)."""

    exit_code = 2

    def __init__(self, what: str, uri: str, command: str, reason: str):
        self.what = what
        self.uri = uri
        self.command = command
        self.reason = reason
        super().__init__(f"{what} at {uri} refused to {command}: {reason}")


class FlightAborted(CfkitError):
    """A flight landed before its end (link lost, low battery, lost tracking, geofence, camera gone)."""

    exit_code = 1

    def __init__(self, reason: str, detail: str = "", outcome: str = ""):
        self.reason = reason
        self.detail = detail
        self.outcome = outcome
        super().__init__(f"landed early, {reason}{f': {detail}' if detail else ''}{f' ({outcome})' if outcome else ''}")


class ServiceFailed(CfkitError):
    """A simulated server stopped on an error it did not expect (a bug; its traceback is logged)."""

    exit_code = 1  # the run began and failed

    def __init__(self, what: str, reason: str):
        self.what = what
        self.reason = reason
        super().__init__(f"{what} failed and stopped: {reason} (a bug in cfkit; its traceback is logged above)")
