"""Inputs are never outputs: the one check every command makes of the paths it will write, before any work.

Each command calls `check_paths` with its inputs (option -> path or paths) and every file it
will write (the PNG beside an EXR, a fit's report and plots, masks), and any folder it writes
into. It refuses, with one line naming the option and the path:

* an output that is one of the inputs: the same path once resolved (symbolic links, `..`), or
  the same file by inode (a hard link) — `precompute --params p.json -o p.json` would replace
  the parameters with an npz;
* an output file that is an existing folder, or an empty path (`-o ''`: argparse's type
  `output_path` refuses it while parsing);
* an output folder that cannot be created or written, without creating anything: the nearest
  existing folder above must be a writable folder (atomic_io creates the rest when the outputs
  are written, so a refused command leaves no empty folder behind);
* a folder output (`--export-exr FOLDER`, `demo -o FOLDER`) that is a file, or that holds an
  input or another output under a name the command writes there.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Callable, Iterable, Mapping, Union

from atmos_warp.errors import InputFileError, OptionError

#: An input option's value: one path, several (repeated options, positional files), or none.
PathOrPaths = Union[str, os.PathLike, Iterable[Union[str, os.PathLike]], None]


def output_path(text: str) -> Path:
    """argparse type of an output path: refuses an empty one while parsing."""
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty path; give a file name")
    return Path(text)


def _paths(value) -> list[Path]:
    if value is None:
        return []
    if isinstance(value, (str, os.PathLike)):
        return [Path(value)]
    return [Path(item) for item in value if item is not None]


def _same_file(a: Path, b: Path) -> bool:
    a, b = a.expanduser(), b.expanduser()
    if a.resolve() == b.resolve():
        return True
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def _check_creatable_folder(folder: Path) -> None:
    """The folder exists and is writable, or its nearest existing ancestor is a writable folder."""
    folder = folder.expanduser().resolve()
    existing = folder
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise InputFileError(f"output folder {folder} cannot be created: {existing} is a file")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise InputFileError(f"output folder {folder} is not writable" if existing == folder else
                             f"output folder {folder} cannot be created: {existing} is not writable")


def _refuse_inputs(label: str, path: Path, inputs: Mapping[str, list[Path]]) -> None:
    for input_label, input_paths in inputs.items():
        for input_path in input_paths:
            if _same_file(path, input_path):
                raise OptionError(
                    f"{label} {path} is the input {input_label} {input_path}; inputs are never overwritten: give another output path"
                )


def check_paths(
    inputs: Mapping[str, PathOrPaths],
    files: Mapping[str, str | os.PathLike | None],
    folders: Mapping[str, tuple[str | os.PathLike | None, Callable[[str], bool]]] | None = None,
) -> None:
    """Refuse (OptionError / InputFileError, one line) outputs that would destroy an input or cannot be written (module text).

    `inputs`: option -> path or paths; `files`: a label for each output file (`-o`, `-o's PNG`)
    -> path; `folders`: option -> (folder, whether a file name is one the command writes there).
    """
    given = {label: _paths(value) for label, value in inputs.items()}
    for label, path in files.items():
        if path is None:
            continue
        path = Path(path)
        if path.expanduser().is_dir():
            raise OptionError(f"{label} {path} is an existing folder; give a file path")
        _refuse_inputs(label, path, given)
        _check_creatable_folder(path.expanduser().resolve().parent)
    for label, (folder, writes) in (folders or {}).items():
        if folder is None:
            continue
        folder = Path(folder)
        if folder.expanduser().exists() and not folder.expanduser().is_dir():
            raise OptionError(f"{label} {folder} is a file, not a folder")
        def inside(path: Path) -> bool:
            return path.expanduser().resolve().parent == folder.expanduser().resolve() and writes(path.name)

        for input_label, input_paths in given.items():
            for input_path in input_paths:
                if inside(input_path):
                    raise OptionError(
                        f"{label} {folder} would overwrite the input {input_label} {input_path}; "
                        "inputs are never overwritten: give another folder"
                    )
        for file_label, path in files.items():
            if path is not None and inside(Path(path)):
                raise OptionError(f"{label} {folder} would overwrite the output {file_label} {path}; give another folder or name")
        _check_creatable_folder(folder)
