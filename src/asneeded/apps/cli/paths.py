"""Checks on the files and folders a command will write, made at the boundary, before any work.

Every command option that names something to write goes through one of these functions as the
command starts, so that a refused path costs a clear one-line error (exit 2) instead of a
traceback after minutes of simulation:

- :func:`output_folder` (``--out``, ``--report``): not an existing file; an existing folder that
  can be written in, or a missing one whose nearest existing ancestor is a folder that can be
  written in (the command creates the missing folders when it writes).
- :func:`output_file` (``--csv``, ``--patient-state``): not an existing folder; an existing file
  that can be opened for writing, or a missing one whose folder exists or can be created (as
  above; ``create_folders=False`` when the writer makes no folder); optionally one of a set of
  suffixes; with ``replace=True`` (a file replaced atomically
  through a temporary file beside it) its folder must be writable even when the file exists.
- :func:`plot_file` (``--plot``): :func:`output_file` restricted to :data:`PLOT_SUFFIXES`, the
  image formats matplotlib writes without extra software.
- :func:`input_file` (a CSV to read): an existing file, not a folder, that can be opened.

"Can be written in" is tested, not guessed from permission bits (which say nothing for root or a
read-only file system): a temporary empty file is created in the folder and removed at once.
Nothing else is created; a refused path leaves the file system as it was. The messages name the
option and the path and say what to give instead. Each function returns the path as a
:class:`~pathlib.Path`.
"""

from __future__ import annotations

import contextlib
import os
import stat
import tempfile
from collections.abc import Iterable
from pathlib import Path

from asneeded._validation import ParameterError

__all__ = ["PLOT_SUFFIXES", "input_file", "output_file", "output_folder", "plot_file"]


def _plot_suffixes() -> tuple[str, ...]:
    from matplotlib.backend_bases import FigureCanvasBase

    wanted = (".png", ".pdf", ".svg", ".svgz", ".eps", ".ps", ".jpg", ".jpeg", ".tif", ".tiff")
    known = {f".{kind}" for kind in FigureCanvasBase.get_supported_filetypes()}
    return tuple(s for s in wanted if s in known)


PLOT_SUFFIXES: tuple[str, ...] = _plot_suffixes()
"""Suffixes ``--plot`` takes: PNG, PDF, SVG(Z), (E)PS, JPEG and TIFF, the formats matplotlib writes
with its own backends and Pillow (``.pgf`` needs LaTeX and is left out), case-insensitive."""

_MAX_SHOWN = 120
_DEFAULT_NAME_MAX = 255  # bytes per path component (Linux, macOS, Windows)
_DEFAULT_PATH_MAX = 4096  # bytes per path (Linux)


def _shown(path: Path | str) -> str:
    """The path as a message shows it: control characters escaped, very long ones shortened."""
    text = str(path)
    text = "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)
    if len(text) > _MAX_SHOWN:
        text = f"{text[: _MAX_SHOWN // 2]}...{text[-_MAX_SHOWN // 2 :]}"
    return text


def _refuse(option: str, path: Path | str, why: str) -> ParameterError:
    return ParameterError(f"{option} {_shown(path)}: {why}")


def _as_path(path: str | Path, option: str) -> Path:
    text = os.fspath(path)
    if "\x00" in text:
        raise _refuse(option, path, "a path cannot hold a NUL character")
    try:
        os.fsencode(text)
    except UnicodeError:
        raise _refuse(option, path, "the path cannot be encoded for this file system") from None
    return Path(text)


def _kind(option: str, path: Path) -> str:
    """What is at ``path``: "dir", "file" (anything else), "broken-link" or "missing"."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return "missing"
    except NotADirectoryError:
        return "missing"  # an ancestor is a file: found by the folder check
    except OSError as exc:
        raise _refuse(option, path, f"cannot be looked up: {exc.strerror or exc}") from None
    if stat.S_ISLNK(st.st_mode):
        try:
            st = os.stat(path)
        except FileNotFoundError:
            return "broken-link"
        except OSError as exc:
            raise _refuse(option, path, f"cannot be looked up: {exc.strerror or exc}") from None
    return "dir" if stat.S_ISDIR(st.st_mode) else "file"


def _nearest_existing(option: str, path: Path) -> Path:
    """``path`` or its nearest ancestor that exists (absolute)."""
    probe = path.absolute()
    while _kind(option, probe) == "missing" and probe.parent != probe:
        probe = probe.parent
    return probe


def _check_lengths(option: str, path: Path) -> None:
    """Refuse a path too long for the file system (before any look-up, which would fail)."""
    try:
        name_max = os.pathconf(path.anchor or ".", "PC_NAME_MAX")
        path_max = os.pathconf(path.anchor or ".", "PC_PATH_MAX")
    except (OSError, ValueError, AttributeError):
        name_max, path_max = _DEFAULT_NAME_MAX, _DEFAULT_PATH_MAX
    for part in path.parts:
        if len(os.fsencode(part)) > name_max:
            raise _refuse(option, path, f"a file or folder name is longer than {name_max} bytes")
    if len(os.fsencode(str(path.absolute()))) >= path_max:
        raise _refuse(option, path, f"the path is longer than {path_max - 1} bytes")


def _check_writable_folder(option: str, path: Path, folder: Path) -> None:
    """``folder`` exists: it must be a folder a file can be created in (tested with one)."""
    if _kind(option, folder) != "dir":
        raise _refuse(
            option, path, f"{_shown(folder)} is a file, so no folder can be made inside it"
        )
    try:
        fd, probe = tempfile.mkstemp(prefix=".asneeded-write-check-", dir=folder)
    except OSError as exc:
        where = "" if folder == path.absolute() else f" {_shown(folder)}"
        reason = exc.strerror or type(exc).__name__
        raise _refuse(option, path, f"cannot write in the folder{where}: {reason}") from None
    os.close(fd)
    with contextlib.suppress(OSError):
        os.unlink(probe)


def output_folder(path: str | Path, option: str) -> Path:
    """Check a folder a command will write files into (see the module); return it as a Path.

    Raises ParameterError naming ``option`` (e.g. ``"--out"``) when the path is an existing
    file, a broken link, too long, or when no file can be created in it or in the ancestor the
    command would create it in.
    """
    p = _as_path(path, option)
    _check_lengths(option, p)
    kind = _kind(option, p)
    if kind == "broken-link":
        raise _refuse(option, p, "is a broken symbolic link; give a folder")
    if kind == "file":
        raise _refuse(option, p, "is an existing file; give a folder (created if missing)")
    _check_writable_folder(option, p, _nearest_existing(option, p))
    return p


def output_file(
    path: str | Path,
    option: str,
    suffixes: Iterable[str] | None = None,
    *,
    replace: bool = False,
    create_folders: bool = True,
) -> Path:
    """Check a file a command will write (see the module); return it as a Path.

    ``suffixes`` (e.g. ``(".png", ".pdf")``, compared case-insensitively) restricts the file's
    suffix. ``replace``: the writer replaces the file through a temporary file beside it, so the
    folder must be writable even when the file exists. ``create_folders=False``: the writer
    does not create missing folders, so the file's folder must exist. Raises ParameterError
    naming ``option`` when the path is an existing folder, a broken link, too long, has another
    suffix, or cannot be written.
    """
    p = _as_path(path, option)
    _check_lengths(option, p)
    kind = _kind(option, p)
    if kind == "dir":
        raise _refuse(option, p, "is a folder; give a file name")
    if kind == "broken-link":
        raise _refuse(option, p, "is a broken symbolic link; give a file name")
    if suffixes is not None:
        allowed = tuple(s.lower() for s in suffixes)
        if p.suffix.lower() not in allowed:
            what = f"the suffix {p.suffix!r}" if p.suffix else "no suffix"
            raise _refuse(
                option, p, f"has {what}; the file must end in one of {', '.join(allowed)}"
            )
    folder = p.absolute().parent
    if not create_folders and _kind(option, folder) == "missing":
        raise _refuse(option, p, f"the folder {_shown(folder)} does not exist")
    if kind == "file":
        if replace:
            _check_writable_folder(option, p, folder)
        try:
            fd = os.open(p, os.O_WRONLY | os.O_APPEND | os.O_NONBLOCK)  # nothing is written
        except OSError as exc:
            reason = exc.strerror or type(exc).__name__
            raise _refuse(option, p, f"cannot write the existing file: {reason}") from None
        os.close(fd)
    else:
        _check_writable_folder(option, p, _nearest_existing(option, folder))
    return p


def input_file(path: str | Path, option: str) -> Path:
    """Check a file a command will read: it exists, is not a folder and can be opened for
    reading. Raises ParameterError naming ``option`` (an argument's name, e.g. ``"CSV"``)."""
    p = _as_path(path, option)
    _check_lengths(option, p)
    kind = _kind(option, p)
    if kind == "missing":
        raise _refuse(option, p, "no such file")
    if kind == "broken-link":
        raise _refuse(option, p, "is a broken symbolic link; give a file")
    if kind == "dir":
        raise _refuse(option, p, "is a folder; give a file")
    try:
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK)
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise _refuse(option, p, f"cannot be read: {reason}") from None
    os.close(fd)
    return p


def plot_file(path: str | Path, option: str = "--plot") -> Path:
    """:func:`output_file` for a figure: the suffix must be one of :data:`PLOT_SUFFIXES`."""
    return output_file(path, option, PLOT_SUFFIXES)
