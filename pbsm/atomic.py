"""Complete-or-absent output: temporary names, fsync, exclusive links, and clean-up of orphans.

A file is written under a temporary name in its target folder, flushed to disk, and only then given
its name, without replacing an existing file unless asked to (a hard link fails if the name exists,
so of two concurrent writers one wins and the other is told).  A temporary name carries the id of
the process that made it, so a later run can remove the leftovers of a process that was killed.

Examples
--------
>>> import tempfile, pathlib
>>> folder = pathlib.Path(tempfile.mkdtemp())
>>> write_file(folder / "a.txt", "complete\\n")
>>> (folder / "a.txt").read_text()
'complete\\n'
"""

from __future__ import annotations

import errno
import os
import shutil
import stat
import tempfile
from pathlib import Path

__all__ = ["TEMP_MARK", "check_writable", "write_file", "read_small_file", "temp_dir", "remove_orphans"]

TEMP_MARK = ".pbsm-tmp-"  # temporary names: <prefix>.pbsm-tmp-<pid>-<random>
_NO_HARD_LINKS = (errno.EPERM, errno.EOPNOTSUPP, errno.ENOSYS, errno.EMLINK)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def check_writable(path: Path, force: bool = False) -> None:
    """Raise ``FileExistsError`` or ``PermissionError`` (naming ``path``) unless ``path`` can be written.

    Called before a long computation, so that a bad output path is reported at once.
    """
    path = _through_links(Path(path))
    if path.is_dir():
        raise IsADirectoryError(f"{path} is a folder, not a file")
    if path.exists() and not force:
        raise FileExistsError(f"{path} exists; use --force to overwrite it")
    parent = path.parent
    if not parent.is_dir():
        raise FileNotFoundError(f"{path} cannot be written: the folder {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise PermissionError(f"{path} cannot be written: the folder {parent} is not writable")


def _through_links(path: Path) -> Path:
    """The file a symbolic link ``path`` points to (followed to the end), else ``path``: an output given
    as a link is written through it, into its target, and the link is kept."""
    return Path(os.path.realpath(path)) if path.is_symlink() else path


def _temp_name(prefix: str) -> str:
    return f"{prefix}{TEMP_MARK}{os.getpid()}-"


def write_file(path: Path, data: str | bytes, force: bool = False, through_links: bool = True) -> None:
    """Write ``data`` to ``path`` completely or not at all.

    The data go to a temporary file beside ``path``, are flushed and fsynced, and the file is then
    linked to ``path``, which fails with ``FileExistsError`` if ``path`` exists (``force`` replaces it
    instead, atomically).  A ``path`` that is a symbolic link is written through: its target gets the
    data and the link stays (``through_links=False``: the link itself is replaced, with ``force``).
    On any error, an interrupt included, the temporary file is removed; an error of the file system
    (a full disk, a read-only folder) names ``path``.
    """
    path = _through_links(Path(path)) if through_links else Path(path)
    raw = data.encode("utf-8") if isinstance(data, str) else data
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=_temp_name(f".{path.name}"))
    except OSError as err:
        raise _naming(err, path) from None
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(raw)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        if force:
            os.replace(tmp, path)
        else:
            try:
                os.link(tmp, path)
                os.unlink(tmp)
            except FileExistsError:
                raise FileExistsError(f"{path} exists; use --force to overwrite it") from None
            except OSError as err:
                if err.errno not in _NO_HARD_LINKS:
                    raise
                if path.exists():  # a file system without hard links: check, then rename
                    raise FileExistsError(f"{path} exists; use --force to overwrite it") from None
                os.rename(tmp, path)
        _fsync_dir(path.parent)
    except FileExistsError:
        Path(tmp).unlink(missing_ok=True)
        raise
    except OSError as err:
        Path(tmp).unlink(missing_ok=True)
        raise _naming(err, path) from None
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def read_small_file(path: Path, max_bytes: int) -> bytes | None:
    """The bytes of ``path`` if it is a regular file (not a link, a FIFO or a device) of at most
    ``max_bytes``, else ``None`` (also when it cannot be read): opened without following a link and
    without blocking, so a file of a cache replaced by a FIFO or a link to ``/dev/zero`` neither hangs
    nor fills the memory."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOFOLLOW", 0))
    except OSError:
        return None
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            return None
        raw = os.read(fd, max_bytes + 1)
    except OSError:
        return None
    finally:
        os.close(fd)
    return raw if len(raw) <= max_bytes else None


def _naming(err: OSError, path: Path) -> OSError:
    """``err`` (of the same type and errno) with a message that names ``path``."""
    named = type(err)(f"{path} cannot be written ({err.strerror or err})")
    named.errno = err.errno
    return named


def temp_dir(parent: Path, prefix: str) -> Path:
    """A new temporary folder in ``parent`` whose name :func:`remove_orphans` recognises."""
    return Path(tempfile.mkdtemp(dir=parent, prefix=_temp_name(prefix)))


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_orphans(folder: Path, prefix: str = "") -> list[Path]:
    """Remove the temporary files and folders in ``folder`` (whose names start with ``prefix``) left
    by processes that no longer run.

    Returns what was removed.  Entries of running processes (a concurrent build) are kept.
    """
    removed = []
    try:
        entries = list(Path(folder).iterdir())
    except OSError:
        return removed
    for entry in entries:
        head, mark, tail = entry.name.partition(TEMP_MARK)
        if not mark or not head.startswith(prefix):
            continue
        pid_text = tail.split("-", 1)[0]
        if not pid_text.isdigit() or int(pid_text) == os.getpid() or _alive(int(pid_text)):
            continue  # not ours, or of a running process (this one's are removed where they are made)
        try:
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry)
            else:
                entry.unlink()
            removed.append(entry)
        except OSError:
            pass
    return removed


def caused_by_interrupt(err: BaseException) -> bool:
    """Whether ``err`` was caused by a Ctrl-C: a ``KeyboardInterrupt`` in its chain of causes and contexts
    (one inside CasADi's NumPy conversion surfaces as a ``SystemError``, one inside an extension module's
    initialisation as an ``ImportError``)."""
    seen = set()
    while err is not None and id(err) not in seen:
        if isinstance(err, KeyboardInterrupt):
            return True
        seen.add(id(err))
        err = err.__cause__ or err.__context__
    return False
