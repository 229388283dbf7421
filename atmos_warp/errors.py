"""User-facing errors.

Every mistake a user can make (a bad file, key, value or option) raises a subclass of
`AtmosWarpError` whose message names the thing, the value and what is valid. The CLI prints
that message on one line and exits with status 2; no traceback is shown for these.
"""


class AtmosWarpError(Exception):
    """A user mistake or an unusable input, explained in one line."""


class ParameterError(AtmosWarpError, ValueError):
    """An atmosphere parameter is missing, unknown, or out of its valid range."""


class InputFileError(AtmosWarpError):
    """A file that the user named cannot be read or does not have the expected content."""


class OptionError(AtmosWarpError, ValueError):
    """A command-line option (size, order count, camera, ...) is out of range."""


class WorkerProcessDied(RuntimeError):
    """A worker process of a split precompute ended mid-run (killed, out of memory): not the user's
    mistake, but explained in one line too; the CLI exits with status 1 (atmos_warp/parallel.py)."""
