"""Atomic file output: write to a temporary name in the same folder, then rename.

A reader (or a crash, or Ctrl-C, SIGTERM, SIGHUP: atmos_warp.interrupts) never sees a
half-written file: either the old file or the complete new one is there. Every output of the
project goes through `atomic_output`.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path

from .errors import InputFileError
from .interrupts import raise_if_stopped, stopping_signals_blocked


def ensure_writable_folder(path: str | os.PathLike) -> Path:
    """Create the folder of `path` if needed; raise a clear error if it cannot be written."""
    folder = Path(path).expanduser().resolve().parent
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise InputFileError(f"output folder {folder} cannot be created: {error.strerror}") from None
    if not os.access(folder, os.W_OK | os.X_OK):
        raise InputFileError(f"output folder {folder} is not writable")
    return folder


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike, suffix: str | None = None):
    """Yield a temporary path next to `path`; on success rename it onto `path`.

    On any exception (KeyboardInterrupt included) the temporary file is removed and `path`
    is left untouched. `suffix` keeps the extension for writers that look at it.
    """
    target = Path(path).expanduser()
    folder = ensure_writable_folder(target)
    suffix = target.suffix if suffix is None else suffix
    temporary = None
    try:
        # Blocked, a stopping signal (atmos_warp.interrupts) cannot fall between the file's creation
        # and `temporary` naming it, where the cleanup below would not know the file.
        with stopping_signals_blocked():
            descriptor, temporary = tempfile.mkstemp(prefix=f".{target.name}.", suffix=f".partial{suffix}", dir=folder)
            os.close(descriptor)
        yield Path(temporary)
        raise_if_stopped()  # a stopping signal swallowed meanwhile: do not commit
        # mkstemp makes the file private (0600); give the output ordinary permissions.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(temporary, 0o666 & ~umask)
        os.replace(temporary, target)
    except BaseException:
        if temporary is not None:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(temporary)
        raise


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    with atomic_output(path) as temporary:
        temporary.write_text(text)


@contextlib.contextmanager
def staged_folder(folder: str | os.PathLike):
    """Yield a hidden staging folder beside `folder`; on success its files become `folder`'s.

    For a command that writes many files into one folder (the demo): none of them appears in
    `folder` until all were written; on any exception (a stopping signal included) the staging
    folder is removed and `folder` is left as it was (not created, if it was not there). A new
    `folder` is the staging folder renamed; into an existing one each file moves by one rename,
    replacing a file of the same name and keeping the others.
    """
    target = Path(folder).expanduser()
    parent = ensure_writable_folder(target)
    with stopping_signals_blocked():
        staging = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".partial", dir=parent))
    try:
        yield staging
        raise_if_stopped()
        with stopping_signals_blocked():
            if not target.exists():
                os.rename(staging, target)
            else:
                for item in sorted(staging.iterdir()):
                    os.replace(item, target / item.name)
                staging.rmdir()
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
