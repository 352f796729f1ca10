"""Checking where a command will write, before it does any work.

Every command that takes ``--out`` (or another output path) calls one of these
first, so that a path that cannot be written is reported as one line
(``error: ...``, exit code 2) before minutes of planning, not as a traceback
after them.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from endonav.errors import EndoNavError

__all__ = ["check_output_dir", "check_output_file"]


def _first_existing_parent(path: Path) -> Path:
    """The nearest ancestor of ``path`` that exists (the folder a new path would be made in)."""
    p = path.parent
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def _check_writable_folder(folder: Path, option: str, path: Path) -> None:
    """Raise unless files can be created in ``folder`` (tried for real: ``os.access`` lies for root)."""
    if not folder.is_dir():
        raise EndoNavError(f"{option} {path}: {folder} is not a folder")
    try:
        fd, probe = tempfile.mkstemp(prefix=".endonav-write-check-", dir=folder)
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise EndoNavError(f"{option} {path}: cannot write in {folder} ({reason}); choose a writable location") from None
    os.close(fd)
    os.unlink(probe)


def check_output_file(path, option: str = "--out", suffixes: tuple[str, ...] = ()) -> Path:
    """Check that a file can be written at ``path``; returns it as a ``Path``.

    Parameters
    ----------
    path : str or Path
        The file the command will write (it may exist: it is replaced).
    option : str
        The option that named it, for the message (``"--out"``, ``"--depth"``).
    suffixes : tuple of str
        Accepted endings (``(".png",)``); empty accepts any.

    Raises
    ------
    EndoNavError
        The path is a folder, has the wrong ending, or its folder cannot be written.
    """
    path = Path(path)
    if suffixes and not str(path).lower().endswith(tuple(s.lower() for s in suffixes)):
        raise EndoNavError(f"{option} {path} must end in {' or '.join(suffixes)}")
    if path.is_dir():
        raise EndoNavError(f"{option} {path} is a folder; expected a file name")
    parent = path.parent if path.parent.exists() else _first_existing_parent(path)
    if parent.exists() and not parent.is_dir():
        raise EndoNavError(f"{option} {path}: {parent} is a file, not a folder")
    if path.exists() and not os.access(path, os.W_OK):
        raise EndoNavError(f"{option} {path} exists and cannot be overwritten (permission denied)")
    _check_writable_folder(parent, option, path)
    return path


def check_output_dir(path, option: str = "--out") -> Path:
    """Check that ``path`` is, or can become, a folder the command can write in.

    Parameters
    ----------
    path : str or Path
    option : str
        The option that named it, for the message.

    Raises
    ------
    EndoNavError
        The path is an existing file, lies under a file, or cannot be written.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise EndoNavError(f"{option} {path} is a file; expected a folder")
    if path.is_dir():
        _check_writable_folder(path, option, path)
        return path
    parent = _first_existing_parent(path)
    if not parent.is_dir():
        raise EndoNavError(f"{option} {path}: {parent} is a file, not a folder")
    _check_writable_folder(parent, option, path)
    return path

