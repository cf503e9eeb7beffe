"""Output files and folders: checked before any work, written whole or not at all.

The rules every command that writes follows:

- **Checked first.** :func:`check_output_file` and :func:`check_output_dir` run
  before any computation. They refuse an empty path; a file output that names a
  folder (``.``, ``..``, a trailing ``/``); an output that is one of the command's
  input files, compared by resolved path and by file identity (device and inode,
  so a hard link is caught too); an existing target that is not a regular file
  (a device, a named pipe, a socket, a folder where a file is wanted); a missing
  or non-writable parent folder. A folder that is replaced whole (the report)
  must not hold the current folder nor any input file.
- **Symbolic links are followed.** An output path that is a symbolic link writes
  the file or folder the link points to, and the link is kept: ``--out link.csv``
  with ``link.csv -> runs/a.csv`` replaces ``runs/a.csv``. A dangling link
  creates its target.
- **Atomic.** A file is written to a temporary file beside its target and moved
  onto it with :func:`os.replace`; a set of files (:func:`whole_folder`) is moved
  into its folder only once all are written, and put back as it was if a move
  fails. An interrupted or failed write leaves the old file as it was.
- **Permissions** are what the user's umask gives, as for a plain ``open()``:
  files ``0o666 & ~umask``, folders ``0o777 & ~umask``.
- **Temporaries never outlive their command.** Each is named after this host and
  process (``.NAME.lavctl-HOST-PID-...``), is removed when the command fails or is
  interrupted, and one that a killed process left (its process is gone) is swept
  by the next write to the same folder.
"""

from __future__ import annotations

import csv
import ctypes
import ctypes.util
import errno
import math
import os
import re
import shutil
import socket
import stat
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from .errors import LavctlError

__all__ = ["umask", "file_mode", "dir_mode", "temp_prefix", "stale_temporaries", "remove_path", "sweep_stale",
    "input_problem", "make_temp_dir", "check_output_file", "check_output_dir", "cancel_commits", "atomic_path",
    "replace_folder", "recover_folder", "whole_folder", "write_columns_csv", "finite_or_none", "json_ready"]

_HOST = re.sub(r"[^A-Za-z0-9]", "_", socket.gethostname())[:32] or "host"
_TEMP_NAME = re.compile(r"^\.(?P<name>.*)\.lavctl-(?P<host>[A-Za-z0-9_]+)-(?P<pid>\d+)-")


def umask() -> int:
    """The process's umask (read without changing it where /proc tells it)."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)  # no other portable way to read it
    os.umask(mask)
    return mask


def file_mode() -> int:
    """Permission bits of a new file: what ``open()`` would give under the umask."""
    return 0o666 & ~umask()


def dir_mode() -> int:
    """Permission bits of a new folder: what ``mkdir`` would give under the umask."""
    return 0o777 & ~umask()


#: Longest output name kept whole in its temporary's name: the temporary adds about 70 characters
#: (host, process, random part, suffix), and a name may have 255 on most file systems.
_TEMP_STEM_MAX = 120


def _temp_stem(name: str) -> str:
    """``name`` as its temporaries carry it: whole, or cut and a hash of the whole added when long."""
    if len(name.encode()) <= _TEMP_STEM_MAX:
        return name
    import hashlib

    return name.encode()[:80].decode(errors="ignore") + "~" + hashlib.sha256(name.encode()).hexdigest()[:16]


def temp_prefix(name: str) -> str:
    """Prefix of a temporary for ``name``, naming this host and process so a sweep can tell stale ones.

    A long ``name`` (a legal 250-character one) is shortened in it, so that the temporary's name
    still fits the file system's limit: it used to fail after the work, when the file was written.
    """
    return f".{_temp_stem(name)}.lavctl-{_HOST}-{os.getpid()}-"


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # EPERM: someone else's live process
        return True
    return True


def stale_temporaries(folder, name: str | None = None) -> list[Path]:
    """Temporaries in ``folder`` (of ``name``, or any) left by a process of this host that is gone."""
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return []
    stale = []
    for entry in entries:
        m = _TEMP_NAME.match(entry.name)
        if m is None or m["host"] != _HOST or (name is not None and m["name"] != _temp_stem(name)):
            continue
        pid = int(m["pid"])
        if pid != os.getpid() and not _pid_alive(pid):
            stale.append(Path(entry.path))
    return stale


def remove_path(path) -> None:
    """Remove a file, link or folder tree; quietly, since it is cleanup of our own temporaries."""
    path = Path(path)
    try:
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)
    except OSError:
        pass


def sweep_stale(folder, name: str | None = None) -> int:
    """Remove the temporaries in ``folder`` that killed lavctl processes left; returns how many."""
    stale = stale_temporaries(folder, name)
    for path in stale:
        remove_path(path)
    return len(stale)


def make_temp_dir(parent, name: str) -> Path:
    """A fresh folder in ``parent`` for building ``name``, with the umask's permissions."""
    tmp = Path(tempfile.mkdtemp(prefix=temp_prefix(name), dir=parent))
    tmp.chmod(dir_mode())  # mkdtemp makes it private
    return tmp


# --- the checks, before any work ---------------------------------------------------------

def _kind(mode: int) -> str:
    for test, what in ((stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISFIFO, "a named pipe"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return what
    return "not a regular file"


def input_problem(path, max_bytes: int) -> str | None:
    """What makes ``path`` no input file to read whole, or None (a missing file is the reader's to name).

    A device, a pipe or a socket (``/dev/zero`` never ends), and a file over ``max_bytes``
    (:data:`lavctl.bounds.MAX_TOML_BYTES`, :data:`lavctl.bounds.MAX_CSV_BYTES`), are refused
    before a byte is read.
    """
    try:
        st = os.stat(path)
    except OSError:
        return None
    if stat.S_ISDIR(st.st_mode) or stat.S_ISREG(st.st_mode):
        if stat.S_ISREG(st.st_mode) and st.st_size > max_bytes:
            return f"is {st.st_size / 1024**2:.0f} MB; an input file here is at most {max_bytes / 1024**2:.0f} MB"
        return None
    return f"is {_kind(st.st_mode)}, not a file to read"


def _where(option: str, text: str) -> str:
    return f"{option} {text}" if option else text


def _identity(path):
    try:
        st = os.stat(path)
    except OSError:
        return None
    return st.st_dev, st.st_ino


def _check_parent(parent: Path, where: str) -> None:
    if parent.exists() and not parent.is_dir():
        raise LavctlError(f"{where}: {parent} is not a folder")
    if not parent.is_dir():
        raise LavctlError(f"{where}: folder {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise LavctlError(f"{where}: folder {parent} is not writable")


def check_output_file(path, *, inputs=(), option: str = "") -> Path:
    """Refuse, before any work, a path a command must not write a file to; returns where it will write.

    Parameters
    ----------
    path : str or os.PathLike
        The output file as the user gave it.
    inputs : iterable of str or os.PathLike
        The command's input files (model, gains, data); the output may be none of them.
    option : str
        The option that gave the path (``"--out"``), named in the messages.

    Returns
    -------
    pathlib.Path
        The file that will be written: ``path`` resolved, symbolic links followed.

    Raises
    ------
    LavctlError
        One line naming the option and path and what is wrong.
    """
    text = "" if path is None else os.fspath(path)
    if not text.strip():
        raise LavctlError(f"{_where(option, repr(text))}: empty path; name a file")
    where = _where(option, text)
    if text.endswith(("/", os.sep)) or Path(text).name in ("", ".", ".."):
        raise LavctlError(f"{where}: names a folder; name a file")
    target = Path(os.path.realpath(text))
    try:
        st = os.stat(target)
    except (FileNotFoundError, NotADirectoryError):  # the parent's check says which
        st = None
    except OSError as exc:
        raise LavctlError(f"{where}: cannot be examined ({exc.strerror})") from None
    if st is not None:
        if stat.S_ISDIR(st.st_mode):
            raise LavctlError(f"{where}: is a directory, not a file")
        if not stat.S_ISREG(st.st_mode):
            raise LavctlError(f"{where}: is {_kind(st.st_mode)}; lavctl writes regular files only")
    _check_parent(target.parent, where)
    ident = None if st is None else (st.st_dev, st.st_ino)
    for given in inputs:
        if given is None:
            continue
        if Path(os.path.realpath(given)) == target or (ident is not None and _identity(given) == ident):
            raise LavctlError(f"{where}: refusing to overwrite an input file ({given}); write to a new path")
    return target


def check_output_dir(path, *, inputs=(), option: str = "", replace: bool = True) -> Path:
    """Refuse, before any work, a folder a command must not write to; returns where it will write.

    Parameters
    ----------
    path : str or os.PathLike
        The output folder as the user gave it (it need not exist; its parent must).
    inputs : iterable of str or os.PathLike
        The command's input files.
    option : str
        The option or argument that gave the path, named in the messages.
    replace : bool
        True where the folder is replaced whole (the report): then it may hold
        neither the current folder (``.``, ``..``) nor an input file. False where
        files are only added to it (synthetic data): ``.`` is then a fine folder.

    Returns
    -------
    pathlib.Path
        The folder that will be written: ``path`` resolved, symbolic links followed.
    """
    text = "" if path is None else os.fspath(path)
    if not text.strip():
        raise LavctlError(f"{_where(option, repr(text))}: empty path; name a folder")
    where = _where(option, text)
    target = Path(os.path.realpath(text))
    if replace:
        here = Path(os.path.realpath(os.getcwd()))
        if target == here or target in here.parents:
            raise LavctlError(f"{where}: is the current folder or holds it, and the report replaces its folder "
                              "whole; name a folder of its own (e.g. reports)")
    try:
        st = os.stat(target)
    except (FileNotFoundError, NotADirectoryError):
        st = None
    except OSError as exc:
        raise LavctlError(f"{where}: cannot be examined ({exc.strerror})") from None
    if st is not None:
        if not stat.S_ISDIR(st.st_mode):
            if stat.S_ISREG(st.st_mode):
                raise LavctlError(f"{where}: exists and is not a directory")
            raise LavctlError(f"{where}: is {_kind(st.st_mode)}, not a directory")
        if not os.access(target, os.W_OK | os.X_OK):
            raise LavctlError(f"{where}: folder is not writable")
    _check_parent(target.parent, where)
    if replace:
        for given in inputs:
            if given is None:
                continue
            real = Path(os.path.realpath(given))
            if target in real.parents:
                raise LavctlError(f"{where}: holds the input file {given}, which replacing the folder would "
                                  "remove; name another folder")
    return target


# --- writing -----------------------------------------------------------------------------

def _name_fault(exc: OSError, path) -> None:
    """Give a write fault without a file name (ENOSPC on write) the name of the file being written."""
    if isinstance(exc, OSError) and exc.filename is None:
        exc.filename = str(path)


#: An exception that must stop every commit from now on (set by the CLI when a signal ends the command).
commits_cancelled: BaseException | None = None


def cancel_commits(exc: BaseException | None) -> None:
    """From now on, raise ``exc`` instead of committing any output (None: commit again).

    The CLI sets it when SIGINT or SIGTERM arrives: if the exception raised for the signal is
    swallowed somewhere (a library's bare ``except:``), the command may go on, but no output it
    finishes is moved into place, and the exception resurfaces at the commit.
    """
    global commits_cancelled
    commits_cancelled = exc


def _check_commit() -> None:
    if commits_cancelled is not None:
        raise commits_cancelled


@contextmanager
def atomic_path(path):
    """Yield a temporary path next to ``path``; on success move it onto ``path``.

    A ``path`` that is a symbolic link is followed: its target is replaced and the
    link kept. The file gets the umask's permissions. On any error or interrupt
    the temporary file is removed and ``path`` is left untouched.
    """
    given = Path(path)
    target = Path(os.path.realpath(given))
    try:  # every writer, the Python API's too: a device or a pipe is never replaced by a file
        mode = os.stat(target).st_mode
    except OSError:
        mode = None
    if mode is not None and not stat.S_ISREG(mode):
        raise LavctlError(f"{given}: is {'a directory' if stat.S_ISDIR(mode) else _kind(mode)}; lavctl writes "
                          "regular files only")
    folder = target.parent
    sweep_stale(folder, target.name)
    fd, tmp = tempfile.mkstemp(prefix=temp_prefix(target.name), suffix=target.suffix[:16] + ".tmp", dir=folder)
    os.close(fd)
    try:
        os.chmod(tmp, file_mode())  # mkstemp makes it 0600
        yield Path(tmp)
        _check_commit()
        os.replace(tmp, target)
    except BaseException as exc:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(exc, OSError):
            _name_fault(exc, given)
        raise


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically (Linux ``renameat2(RENAME_EXCHANGE)``); False where it is not available."""
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError, TypeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    if renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def replace_folder(new: Path, target: Path) -> None:
    """Put the complete folder ``new`` at ``target``, never leaving ``target`` without one of the two.

    Where the system swaps two paths atomically, ``target`` holds the old folder
    until the instant it holds the new one; elsewhere the old is moved aside, the
    new moved in, and the old put back if that fails. The old folder is removed.
    """
    new, target = Path(new), Path(target)
    _check_commit()
    if not target.exists():
        os.replace(new, target)
        return
    if _exchange(new, target):
        remove_path(new)  # now the old folder
        return
    old = target.with_name(temp_prefix(target.name) + "old")
    moved = False
    try:
        os.replace(target, old)
        moved = True
        os.replace(new, target)
    except BaseException:
        if moved and not target.exists():
            os.replace(old, target)
        raise
    remove_path(old)


def recover_folder(target) -> None:
    """Undo what a killed :func:`replace_folder` left: the old folder moved aside and nothing in its place."""
    target = Path(target)
    for path in stale_temporaries(target.parent, target.name):
        if path.name.endswith("-old") and not target.exists():
            os.replace(path, target)
        else:
            remove_path(path)


@contextmanager
def whole_folder(dest):
    """Yield a staging folder; on success its files move into ``dest`` together, else none does.

    ``dest`` is created if missing (then the staging folder itself becomes it, in
    one rename). Into an existing ``dest``, files it already has of the same
    names are moved aside first and put back if any move fails, so a failure
    leaves ``dest`` as it was. Only plain files directly in the staging folder
    are moved; a file of ``dest`` that is a symbolic link is followed (its
    target replaced, the link kept).
    """
    given = Path(dest)
    dest = Path(os.path.realpath(dest))
    created = not dest.exists()
    parent = dest.parent if created else dest
    name = dest.name if created else "staging"
    sweep_stale(parent, name)
    stage = make_temp_dir(parent, name)
    try:
        try:
            yield stage
        except OSError as exc:  # name the file the user asked for, not its temporary
            if exc.filename and Path(exc.filename).is_relative_to(stage):
                exc.filename = str(given / Path(exc.filename).relative_to(stage))
            raise
        _check_commit()
        if created:
            os.rename(stage, dest)  # fails, leaving nothing, if dest appeared meanwhile
            return
        names = sorted(p.name for p in stage.iterdir() if p.is_file())
        aside = stage / ".old"
        aside.mkdir()
        done = []  # (name, where it goes, had an old file)
        final = dest
        try:
            for n in names:
                final = Path(os.path.realpath(dest / n))  # a link in dest is followed, and kept
                had = final.exists()
                if had:
                    os.replace(final, aside / n)
                done.append((n, final, had))
                os.replace(stage / n, final)
        except BaseException as exc:
            if isinstance(exc, OSError):
                _name_fault(exc, final)
            for n, final, had in reversed(done):
                if final.exists() and not (stage / n).exists():
                    os.replace(final, stage / n)
                if had:
                    os.replace(aside / n, final)
            raise
    finally:
        remove_path(stage)


def write_columns_csv(path, columns: dict) -> Path:
    """Write named, equally long columns as CSV with a header row, atomically."""
    path = Path(path)
    with atomic_path(path) as tmp, tmp.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(columns)
        writer.writerows(np.column_stack(list(columns.values())).tolist())
    return path


def finite_or_none(v):
    """``v`` as a float, or None where it is None, infinite or undefined (JSON has no NaN)."""
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def json_ready(obj):
    """``obj`` with numpy scalars and arrays made Python, and NaN and infinities made ``None``.

    Strict JSON has no NaN or Infinity (Python's ``json`` writes them anyway and
    other parsers reject the file); a metric that is not defined is ``null``.
    """
    if isinstance(obj, dict):
        return {str(k): json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_ready(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_ready(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj
