"""Reading user files and writing results, with one clear error per failure.

Every file attnplan reads (problems, plans, trees, maps, secrets) goes through
:func:`read_bytes`, and every file it writes (plans, trees, scenarios, figures, pages,
reports) through :func:`write_atomic`, so the rules below hold everywhere:

- only regular files are read (a FIFO would block, ``/dev/zero`` never ends), and at most
  ``limit`` bytes of them;
- a result replaces its target atomically (a temporary file in the same folder, renamed into
  place), keeps the mode of the file it replaces, and never replaces anything but a regular
  file that may be written: a FIFO, a device node, a socket, a folder or a read-only file is
  refused. A symbolic link is followed: the file it points to is replaced, the link stays.
"""

from __future__ import annotations

import errno
import json
import os
import stat
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from .errors import InputError

# Problem, plan and tree files larger than this are refused before they are parsed: a plan
# of 100,000 robots is about 80 MB, and parsing costs several times a file's size in memory.
MAX_FILE_BYTES = 512 * 2**20

T = TypeVar("T")


def _kind(mode: int) -> str:
    """What a non-regular file is, in words."""
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a named pipe (FIFO)"
    if stat.S_ISCHR(mode):
        return "a character device"
    if stat.S_ISBLK(mode):
        return "a block device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def read_bytes(path: str | os.PathLike[str], what: str = "file", *, limit: int = MAX_FILE_BYTES, pipes: bool = False) -> bytes:
    """The bytes of a regular file of at most ``limit`` bytes.

    With ``pipes``, a pipe is read too (waiting for its writer), for small inputs that people
    pass by process substitution, such as a secret: ``--secret-file <(pass show robots)``.

    Raises
    ------
    InputError
        Naming the path and what went wrong: missing, unreadable, not a regular file
        (FIFO, device, directory), or too large.
    """
    path = Path(path)
    try:
        # O_NONBLOCK: opening a FIFO with no writer returns at once instead of hanging;
        # it changes nothing for a regular file.
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise InputError(f"{path}: no such {what}") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a directory, not a {what}") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror or exc}") from None
    try:
        info = os.fstat(fd)
        if pipes and stat.S_ISFIFO(info.st_mode):
            os.set_blocking(fd, True)
        elif not stat.S_ISREG(info.st_mode):
            raise InputError(f"{path}: is {_kind(info.st_mode)}, not a {what}")
        if info.st_size > limit:
            raise InputError(f"{path}: {what} is {info.st_size:,} bytes; at most {limit:,} are read")
        chunks, size = [], 0
        while size <= limit:  # a file growing while read (or lying about its size) is bounded too
            chunk = os.read(fd, min(1 << 20, limit + 1 - size))
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
        if size > limit:
            raise InputError(f"{path}: {what} is more than {limit:,} bytes; at most {limit:,} are read")
        return b"".join(chunks)
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror or exc}") from None
    finally:
        os.close(fd)


def writable_target(path: str | os.PathLike[str]) -> tuple[Path, os.stat_result | None]:
    """Where a result for ``path`` goes, and the status of the file it replaces (or None).

    Symbolic links are followed to the file they name. Refuses (InputError) a missing
    folder, a target that is not a regular file, and a regular file without write permission.
    """
    path = Path(path)
    target = Path(os.path.realpath(path)) if path.is_symlink() else path
    folder = target.parent if str(target.parent) else Path(".")
    if not folder.is_dir():
        raise InputError(f"{path}: folder {folder} does not exist")
    try:
        info = os.stat(target)
    except FileNotFoundError:
        return target, None
    except OSError as exc:
        raise InputError(f"{path}: cannot write: {exc.strerror or exc}") from None
    if not stat.S_ISREG(info.st_mode):
        raise InputError(f"{path}: is {_kind(info.st_mode)}; refusing to replace it (write to a regular file)")
    # os.access is True for root whatever the mode, so a file without any write bit counts
    # as read-only too: replacing it would defeat what its owner asked for.
    if not os.access(target, os.W_OK) or not info.st_mode & (stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH):
        raise InputError(f"{path}: is read-only; refusing to replace it (make it writable, or remove it, first)")
    return target, info


def check_state_file(path: str) -> None:
    """:class:`InputError` unless a robot's state file can be written at ``path`` (checked at
    start, not after joining the mission)."""
    folder = os.path.dirname(os.path.abspath(path))
    if os.path.isdir(path):
        raise InputError(f"{path}: state file is a folder")
    if not os.path.isdir(folder):
        raise InputError(f"{path}: state file folder {folder} does not exist")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise InputError(f"{path}: state file folder {folder} is not writable")


def load_state_file(path: str, what: str, parse: Callable[[Any], T]) -> T | None:
    """What a robot process saved at ``path`` (:func:`save_state_file`): ``parse`` of its
    JSON, or None when there is no file yet (the robot's first start).

    The file must be one that can be written (:func:`check_state_file`), checked at start.
    ``what`` names the file in messages ("robot state file"); ``parse`` raises ValueError
    (KeyError, TypeError) saying what is wrong.

    Raises
    ------
    InputError
        "PATH: not a WHAT (reason)" for a file that is not JSON or that ``parse`` refuses.
    """
    check_state_file(path)
    if not os.path.exists(path):
        return None
    article = "an" if what[:1].upper() in "AEIOU" else "a"
    try:
        data = json.loads(read_bytes(path, what).decode("utf-8"))
    except RecursionError:
        raise InputError(f"{path}: not {article} {what} (not JSON: nested too deeply)") from None
    except ValueError as exc:
        raise InputError(f"{path}: not {article} {what} (not JSON: {exc})") from None
    try:
        return parse(data)
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        raise InputError(f"{path}: not {article} {what} ({exc})") from None


def save_state_file(path: str, data: Any) -> None:
    """Replace the state file at ``path`` with ``data`` as JSON (atomically: a robot killed
    while saving leaves its previous state)."""
    write_atomic(path, lambda handle: json.dump(data, handle))


def write_atomic(path: str | os.PathLike[str], write: Callable[[Any], None], *, binary: bool = False) -> None:
    """Write a file through ``write(handle)`` so that readers see the old file or the new one.

    ``handle`` is a text handle (UTF-8), or a binary one with ``binary``. The data go to a
    temporary file in the target's folder, which replaces the target only once complete and
    on disk; on any error (a full disk, an interrupt) the temporary file is removed and the
    target is untouched. A replaced file keeps its mode; a new one gets 0666 minus the umask.

    Raises
    ------
    InputError
        When the target may not be replaced (see :func:`writable_target`) or writing fails.
    """
    shown = Path(path)
    target, previous = writable_target(shown)
    folder = target.parent if str(target.parent) else Path(".")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=folder)
    except OSError as exc:
        raise InputError(f"{shown}: cannot write: {exc.strerror or exc}") from None
    try:
        with (os.fdopen(fd, "wb") if binary else os.fdopen(fd, "w", encoding="utf-8")) as handle:
            # mkstemp's 0600 would surprise the user; a replaced file keeps its own mode.
            os.fchmod(fd, stat.S_IMODE(previous.st_mode) & 0o777 if previous else 0o666 & ~_umask())
            if previous is not None and os.geteuid() == 0:
                try:  # as root, keep the owner too (a user's plan stays theirs)
                    os.fchown(fd, previous.st_uid, previous.st_gid)
                except OSError:
                    pass
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, target)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        reason = "no space left on the device" if exc.errno == errno.ENOSPC else (exc.strerror or str(exc))
        raise InputError(f"{shown}: cannot write: {reason}; nothing was written") from None
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask
