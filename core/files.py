"""Output files: the one atomic write, checks of output paths, and OS errors as user errors.

Every file starsmear writes goes through :func:`atomic_write`: the content is
written to a hidden temporary file beside the target and moved into place
only when complete, so a failure, a full disk or Ctrl-C leaves no partial
file.  The file gets the mode a plain ``open(path, "w")`` would give it: the
mode of the file it replaces, else ``0o666`` less the umask.

:func:`check_output` and :func:`check_output_folder` validate a destination
*before* any work starts (an existing folder in the way, a missing or
unwritable folder), and :func:`os_error` turns an ``OSError`` into a
:class:`core.errors.StarsmearError` that names the file.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import stat
import tempfile
import threading
from contextlib import contextmanager
from pathlib import Path

from .errors import StarsmearError

__all__ = ["WriteError", "atomic_write", "write_text", "write_json", "check_output", "check_output_folder",
           "check_free_space", "os_error", "new_file_mode"]

_umask_lock = threading.Lock()


def _umask() -> int:
    try:  # Linux: read it without changing it (os.umask is process-wide and racy)
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    with _umask_lock:
        mask = os.umask(0o022)
        os.umask(mask)
    return mask


def new_file_mode() -> int:
    """Permission bits of a newly created file: ``0o666`` less the umask."""
    return 0o666 & ~_umask()


def _folder(path: Path) -> Path:
    return path.parent if str(path.parent) else Path(".")


class WriteError(StarsmearError):
    """An output could not be written (full disk, permissions, a folder in the way)."""


def os_error(exc: OSError, path, *, action: str = "write") -> WriteError:
    """A one-line user error for ``exc`` raised while trying to ``action`` ``path``."""
    path = Path(path)
    code = getattr(exc, "errno", None)
    if code == errno.ENOSPC or code == errno.EDQUOT:
        return WriteError(f"cannot {action} {path}: no space left on the device")
    if code == errno.EISDIR:
        return WriteError(f"cannot {action} {path}: it is a folder")
    if code in (errno.EACCES, errno.EPERM):
        return WriteError(f"cannot {action} {path}: permission denied")
    if code == errno.EROFS:
        return WriteError(f"cannot {action} {path}: read-only file system")
    if code == errno.ENOENT:
        if _folder(path).is_dir():  # e.g. /proc: a folder that takes no new files
            return WriteError(f"cannot {action} {path}: {_folder(path)} takes no new files")
        return WriteError(f"cannot {action} {path}: the folder {_folder(path)} does not exist")
    if code == errno.ENOTDIR:
        return WriteError(f"cannot {action} {path}: a part of the path is not a folder")
    return WriteError(f"cannot {action} {path}: {exc.strerror or exc}")


def _probe(folder: Path, target: Path) -> None:
    """Create and remove a file in ``folder``: the only reliable test of writability."""
    try:
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{target.name}.", suffix=".probe")
    except OSError as exc:
        raise os_error(exc, target) from None
    os.close(fd)
    os.unlink(tmp)


def check_output(path, *, what: str = "output file") -> Path:
    """Refuse an output path that cannot be written, before any work is done.

    Refused: an existing folder of that name, a missing parent folder, a
    parent that is not a folder or is not writable.  Nothing is left behind.
    """
    path = Path(path)
    if str(path) in ("", "."):
        raise StarsmearError(f"the {what} name is empty")
    if path.is_dir():
        raise StarsmearError(f"{what} {path} is a folder")
    folder = _folder(path)
    if not folder.exists():
        raise StarsmearError(f"cannot write {path}: the folder {folder} does not exist")
    if not folder.is_dir():
        raise StarsmearError(f"cannot write {path}: {folder} is not a folder")
    if _special(path):  # /dev/null, a named pipe: written in place, never replaced
        return path
    if path.exists() and not path.is_file():
        raise StarsmearError(f"{what} {path} exists and is not a regular file")
    _probe(folder, path)
    return path


def _special(path: Path) -> bool:
    """A character device or a named pipe (``-o /dev/null``, ``-o /dev/stdout``)."""
    try:
        mode = path.stat().st_mode
    except OSError:
        return False
    return stat.S_ISCHR(mode) or stat.S_ISFIFO(mode)


def check_output_folder(path, *, what: str = "output folder") -> Path:
    """Refuse an output folder that cannot be created or written (nothing is created)."""
    path = Path(path)
    if path.exists():
        if not path.is_dir():
            raise StarsmearError(f"{what} {path} exists and is not a folder")
        _probe(path, path / "x")
        return path
    parent = _folder(path)
    if not parent.is_dir():
        raise StarsmearError(f"cannot create {what} {path}: the folder {parent} does not exist")
    _probe(parent, path)
    return path


def check_free_space(folder, need_bytes: int, *, what: str = "the output") -> None:
    """Refuse when ``folder``'s file system has less than ``need_bytes`` free."""
    folder = Path(folder)
    free = shutil.disk_usage(folder).free
    if need_bytes > free:
        raise StarsmearError(f"{what} needs about {need_bytes / 2**20:.1f} MiB but only "
                             f"{free / 2**20:.1f} MiB are free in {folder}")


@contextmanager
def atomic_write(path, *, suffix: str = ".tmp"):
    """Yield a temporary path beside ``path``; move it into place only on success.

    Any exception (or interrupt) in the body removes the temporary file; an
    ``OSError`` (full disk, permissions) becomes a :class:`StarsmearError`
    naming ``path``.  ``suffix`` is the temporary file's ending, for writers
    that choose the format by it (``.png``, ``.fits``).  A character device or a named
    pipe (``/dev/null``, ``/dev/stdout``) is written in place.
    """
    path = Path(path)
    if path.is_dir():
        raise StarsmearError(f"cannot write {path}: it is a folder")
    if _special(path):  # a device or pipe is written in place: replacing it would be wrong
        try:
            yield path
        except OSError as exc:
            raise os_error(exc, path) from None
        return
    try:
        mode = stat.S_IMODE(path.stat().st_mode) if path.is_file() else new_file_mode()
        fd, tmp = tempfile.mkstemp(dir=_folder(path), prefix=f".{path.name}.", suffix=suffix)
    except OSError as exc:
        raise os_error(exc, path) from None
    os.close(fd)
    tmp = Path(tmp)
    try:
        yield tmp
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise os_error(exc, path) from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text(path, text: str) -> None:
    """Write ``text`` to ``path`` atomically (UTF-8)."""
    with atomic_write(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def write_json(path, obj) -> None:
    """Write ``obj`` as JSON (sorted keys) to ``path`` atomically."""
    with atomic_write(path) as tmp, open(tmp, "w") as fh:
        json.dump(obj, fh, sort_keys=True)
