"""Reading and writing a folder an agent controls, from the trusted side: the host's only way in.

After an agent ran, every name in the workspace is the agent's. Where the host expects a file there
may be a symbolic link (to `host/key`, to `/proc/self/environ`), a hard link to a file of the host's, a
FIFO that blocks its reader for ever, a device, a file of gigabytes, a folder, or a setuid program; a
folder on the way may have become a link too. Every host read and write of a path in the workspace goes
through this module, whose contract is:

- `read_file(root, path, limit)`: each folder of `path` is entered from `root` with O_NOFOLLOW, so a
  link anywhere on the way is refused, never followed. The file itself must be a regular file with
  exactly one link and at most `limit` bytes, by `lstat` before it is opened; it is opened with
  O_NOFOLLOW and O_NONBLOCK and checked again by `fstat` (the same inode, still regular, one link), so
  one swapped in between (a FIFO, a link) is refused without blocking, and so is a file an agent holds a
  lease on. At most `limit + 1` bytes are read: a file that grew past the limit is refused too.
  A missing file (or folder on the way) raises `FileNotFoundError`; every refusal `UntrustedFileError`.
  `stat_file(root, path)` is the same walk, for the `lstat` of what is there.
- `write_file(root, path, data, mode)`: the folders on the way are entered as above (made where
  missing), the data written to a new temp file (O_EXCL, O_NOFOLLOW) in that real folder, fsynced, and
  renamed over the name: whatever was there (a link, a hard link to a host file, a FIFO) is replaced,
  never written through. With `reclaim=True`, for folders the host owns (`.arbo/`, `.arbo_history/`),
  whatever stands where a folder of the path should be (a link, a file) is removed and a real folder
  made, and a folder at the file's own name is removed; without it, those are refused.
- `clear_setid(root)`: the setuid and setgid bits of everything under `root` are cleared, each through
  an O_PATH|O_NOFOLLOW descriptor of the very inode it looked at (a link swapped in is never followed:
  its target's mode is never touched). `remove_special(root)` removes every link, FIFO, socket and
  device under `root` (a repository's `.git`, which the host's git reads with plain opens). Both walk
  without following links; folders deeper than `MAX_DEPTH` are not walked but closed to other users
  (group and other permissions removed), so nothing below them can be run by anyone but the owner.
  Time is linear in the number of entries.
- `empty_folder(root)`: everything under `root` is removed, `root` kept. Each folder is entered by
  descriptor from its parent (a link is removed, never followed), made writable for its owner where the
  agent closed it, emptied and removed; a folder deeper than `MAX_DEPTH` is first moved up into `root`
  under a fresh name, so no walk holds more than `MAX_DEPTH` descriptors. An agent that keeps writing
  while it runs makes it go round again, a bounded number of times.

`root` itself is trusted (the host made it) and must be a real folder. Linux only (O_PATH, /proc).
"""

from __future__ import annotations

import contextlib
import errno
import os
import secrets
import shutil
import stat
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

from arbo_mcp.workspace.errors import UntrustedFileError

__all__ = [
    "MAX_DEPTH",
    "Sweep",
    "clear_setid",
    "empty_folder",
    "read_file",
    "remove_special",
    "stat_file",
    "write_file",
]

MAX_DEPTH = 64
"""Folders `clear_setid` walks below `root`; deeper ones are closed to other users instead."""

_SETID = stat.S_ISUID | stat.S_ISGID
_WALK = os.O_PATH | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC
_READ_DIR = os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC
_READ = os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_NOCTTY | os.O_CLOEXEC
_KINDS = {
    stat.S_IFDIR: "a folder",
    stat.S_IFIFO: "a FIFO",
    stat.S_IFCHR: "a device",
    stat.S_IFBLK: "a device",
    stat.S_IFSOCK: "a socket",
    stat.S_IFLNK: "a symbolic link",
}


def read_file(root: Path | str, path: str | PurePosixPath, limit: int) -> bytes:
    """The bytes of the regular file `root/path`, on the terms of the module's contract."""
    where = _named(root, path)
    *folders, name = _parts(path)
    fd = _enter(root, folders, where)
    try:
        before = _lstat(fd, name)
        _require_file(before, where, limit)
        try:
            file = os.open(name, _READ, dir_fd=fd)
        except OSError as error:
            raise _refused(where, error) from None
        try:
            after = os.fstat(file)
            same = (after.st_dev, after.st_ino) == (before.st_dev, before.st_ino)
            if not same or not stat.S_ISREG(after.st_mode) or after.st_nlink != 1:
                raise UntrustedFileError(f"{where} changed while the host opened it: it was not read")
            data = _read_at_most(file, limit + 1)
        finally:
            os.close(file)
    finally:
        os.close(fd)
    if len(data) > limit:
        raise UntrustedFileError(f"{where} holds more than {limit} bytes, the most the host reads there")
    return data


def write_file(
    root: Path | str, path: str | PurePosixPath, data: bytes, mode: int = 0o644, *, reclaim: bool = False
) -> None:
    """Replace `root/path` with `data` (a new file of `mode`), on the terms of the module's contract."""
    where = _named(root, path)
    *folders, name = _parts(path)
    fd = _enter(root, folders, where, make=True, reclaim=reclaim, read=True)
    try:
        with contextlib.suppress(FileNotFoundError):
            if stat.S_ISDIR(_lstat(fd, name).st_mode):
                if not reclaim:
                    raise UntrustedFileError(f"{where} is a folder: the host writes a file there")
                shutil.rmtree(name, dir_fd=fd)
        temp = f".{name}.{secrets.token_hex(6)}.tmp"
        file = os.open(
            temp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, 0o600, dir_fd=fd
        )
        try:
            try:
                view = memoryview(data)
                while view:
                    view = view[os.write(file, view) :]
                os.fchmod(file, mode)
                os.fsync(file)
            finally:
                os.close(file)
            os.rename(temp, name, src_dir_fd=fd, dst_dir_fd=fd)
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(temp, dir_fd=fd)
            raise
        os.fsync(fd)
    finally:
        os.close(fd)


def stat_file(root: Path | str, path: str | PurePosixPath) -> os.stat_result:
    """`lstat` of `root/path`, its folders entered as `read_file` does (a link on the way is refused)."""
    *folders, name = _parts(path)
    fd = _enter(root, folders, _named(root, path))
    try:
        return _lstat(fd, name)
    finally:
        os.close(fd)


@dataclass(frozen=True)
class Sweep:
    """What a sweep of a folder changed, as paths relative to it."""

    changed: list[str] = field(default_factory=list)
    """Entries it changed: bits cleared (`clear_setid`), or removed (`remove_special`)."""
    closed: list[str] = field(default_factory=list)
    """Folders deeper than MAX_DEPTH (or that could not be listed), closed to other users instead."""


def clear_setid(root: Path | str) -> Sweep:
    """Clear every setuid and setgid bit under `root` (see the contract), and its own; what changed
    (`.` for `root` itself, which may be a file)."""
    sweep = Sweep()
    root = Path(root)
    info = os.lstat(root)
    if info.st_mode & _SETID and not stat.S_ISLNK(info.st_mode):
        fd = os.open(root.parent, _WALK)
        try:
            if _chmod_inode(fd, root.name, info, lambda m: m & ~_SETID):
                sweep.changed.append(".")
        finally:
            os.close(fd)
    if not stat.S_ISDIR(info.st_mode):
        return sweep
    for parent, name, info, path in _entries(root, sweep.closed):
        if stat.S_ISLNK(info.st_mode) or not info.st_mode & _SETID:
            continue
        if _chmod_inode(parent, name, info, lambda m: m & ~_SETID):
            sweep.changed.append(path)
    return sweep


def remove_special(root: Path | str) -> Sweep:
    """Remove everything under `root` that is neither a regular file nor a folder (links, FIFOs,
    sockets, devices), without following a link; what was removed."""
    sweep = Sweep()
    for parent, name, info, path in _entries(root, sweep.closed):
        if stat.S_ISREG(info.st_mode) or stat.S_ISDIR(info.st_mode):
            continue
        with contextlib.suppress(FileNotFoundError):
            os.unlink(name, dir_fd=parent)
        sweep.changed.append(path)
    return sweep


EMPTY_PASSES = 20
"""How many times `empty_folder` goes over `root` before it gives up on an agent that keeps writing."""


def empty_folder(root: Path | str) -> None:
    """Remove everything inside the folder `root`, on the terms of the module's contract."""
    top = os.open(root, _READ_DIR)
    try:
        os.fchmod(top, stat.S_IMODE(os.fstat(top).st_mode) | stat.S_IRWXU)
        passes = 0
        while names := [entry.name for entry in _listing(top)]:
            moved_up = [_remove(top, name, top, 1) for name in names]
            passes += not any(moved_up)  # a deep tree takes a pass per MAX_DEPTH levels, not counted
            if passes >= EMPTY_PASSES:
                raise UntrustedFileError(f"{root} kept filling while the host emptied it: it is not empty")
    finally:
        os.close(top)


def _remove(parent: int, name: str, top: int, depth: int) -> bool:
    """Remove `name` and everything below it; True if a folder too deep was moved up into `top`."""
    try:
        info = _lstat(parent, name)
    except FileNotFoundError:
        return False
    if not stat.S_ISDIR(info.st_mode):
        with contextlib.suppress(FileNotFoundError):
            os.unlink(name, dir_fd=parent)
        return False
    if depth > MAX_DEPTH:
        os.rename(name, f".deep-{secrets.token_hex(8)}", src_dir_fd=parent, dst_dir_fd=top)
        return True
    _chmod_inode(parent, name, info, lambda m: m | stat.S_IRWXU)
    child = _open_listable(parent, name, info)
    if child is None:
        return False  # swapped or gone since the lstat: the next pass sees what is there now
    try:
        moved_up = [_remove(child, entry.name, top, depth + 1) for entry in _listing(child)]
    finally:
        os.close(child)
    with contextlib.suppress(OSError):
        os.rmdir(name, dir_fd=parent)  # written to meanwhile: the next pass goes on
    return any(moved_up)


def _entries(root: Path | str, closed: list[str]) -> Iterator[tuple[int, str, os.stat_result, str]]:
    """(descriptor of the folder, name, lstat, path under root) of every entry under `root`, depth
    first, never through a link; folders too deep or unlistable are closed to others and not entered."""
    top = os.open(root, _READ_DIR)
    # One descriptor per level (at most MAX_DEPTH + 1 open at once).
    stack: list[tuple[int, tuple[str, ...], Iterator[os.DirEntry]]] = [(top, (), iter(_listing(top)))]
    try:
        while stack:
            fd, where, entries = stack[-1]
            entry = next(entries, None)
            if entry is None:
                os.close(stack.pop()[0])
                continue
            path = (*where, entry.name)
            try:
                info = entry.stat(follow_symlinks=False)
            except OSError:
                continue  # gone since the listing
            yield fd, entry.name, info, "/".join(path)
            if not stat.S_ISDIR(info.st_mode):
                continue
            child = _open_listable(fd, entry.name, info) if len(path) <= MAX_DEPTH else None
            if child is None:
                _chmod_inode(fd, entry.name, info, lambda m: m & ~0o077)
                closed.append("/".join(path))
                continue
            stack.append((child, path, iter(_listing(child))))
    finally:
        for fd, _, _ in stack:
            os.close(fd)


def _listing(fd: int) -> list[os.DirEntry]:
    with os.scandir(fd) as entries:
        return list(entries)


def _open_listable(parent: int, name: str, info: os.stat_result) -> int | None:
    # A folder the agent made unreadable (mode 000) is made readable for its owner first.
    for attempt in range(2):
        try:
            fd = os.open(name, _READ_DIR, dir_fd=parent)
        except PermissionError:
            if attempt or not _chmod_inode(parent, name, info, lambda m: m | stat.S_IRWXU):
                return None
            continue
        except OSError:
            return None
        if (os.fstat(fd).st_dev, os.fstat(fd).st_ino) == (info.st_dev, info.st_ino):
            return fd
        os.close(fd)
        return None
    return None


def _chmod_inode(parent: int, name: str, info: os.stat_result, change) -> bool:
    """Change the mode of the inode `info` describes, if `name` still is it; False if not."""
    try:
        fd = os.open(name, os.O_PATH | os.O_NOFOLLOW | os.O_CLOEXEC, dir_fd=parent)
    except OSError:
        return False
    try:
        now = os.fstat(fd)
        if (now.st_dev, now.st_ino) != (info.st_dev, info.st_ino) or stat.S_ISLNK(now.st_mode):
            return False
        # chmod of an O_PATH descriptor's /proc link changes that inode, and follows nothing else.
        os.chmod(f"/proc/self/fd/{fd}", change(stat.S_IMODE(now.st_mode)))
        return True
    except OSError:
        return False
    finally:
        os.close(fd)


def _parts(path: str | PurePosixPath) -> list[str]:
    pure = PurePosixPath(path)
    parts = [p for p in pure.parts if p != "."]
    if pure.is_absolute() or not parts or ".." in parts:
        raise ValueError(f"{str(path)!r} is not a relative path inside the folder")
    return parts


def _enter(
    root: Path | str,
    folders: list[str],
    where: str,
    *,
    make: bool = False,
    reclaim: bool = False,
    read: bool = False,
) -> int:
    """A descriptor of the real folder `root/folders...`, entered one name at a time without following
    a link. `make`: missing folders are made; `reclaim`: anything else in their place is removed first;
    `read`: the last folder is opened for reading (to fsync it), not O_PATH."""
    try:
        fd = os.open(root, _READ_DIR if read and not folders else _WALK)
    except OSError as error:
        if error.errno in (errno.ELOOP, errno.ENOTDIR):
            raise UntrustedFileError(f"{root} is not a real folder: the host follows no link") from None
        raise
    try:
        for depth, name in enumerate(folders):
            last = depth == len(folders) - 1
            flags = _READ_DIR if read and last else _WALK
            inner = _enter_one(fd, name, flags, where, make=make, reclaim=reclaim)
            os.close(fd)
            fd = inner
    except BaseException:
        os.close(fd)
        raise
    return fd


def _enter_one(fd: int, name: str, flags: int, where: str, *, make: bool, reclaim: bool) -> int:
    for _ in range(3):  # an agent racing the host can make it try again, not make it follow a link
        try:
            return os.open(name, flags, dir_fd=fd)
        except FileNotFoundError:
            if not make:
                raise
            with contextlib.suppress(FileExistsError):
                os.mkdir(name, 0o755, dir_fd=fd)
        except OSError as error:
            if error.errno not in (errno.ELOOP, errno.ENOTDIR):
                raise _refused(where, error) from None
            if not reclaim:
                raise UntrustedFileError(
                    f"{where}: {name!r} on the way is {_kind(fd, name)}, not a folder; the host follows no link"
                ) from None
            with contextlib.suppress(FileNotFoundError):
                os.unlink(name, dir_fd=fd)
    raise UntrustedFileError(f"{where}: {name!r} kept changing while the host made it a folder")


def _lstat(fd: int, name: str) -> os.stat_result:
    return os.stat(name, dir_fd=fd, follow_symlinks=False)


def _require_file(info: os.stat_result, where: str, limit: int) -> None:
    if not stat.S_ISREG(info.st_mode):
        kind = _KINDS.get(stat.S_IFMT(info.st_mode), "not a regular file")
        raise UntrustedFileError(f"{where} is {kind}: the host reads only regular files there")
    if info.st_nlink != 1:
        raise UntrustedFileError(
            f"{where} has {info.st_nlink} hard links: the host reads only files with one link there"
        )
    if info.st_size > limit:
        raise UntrustedFileError(
            f"{where} is {info.st_size} bytes, over the {limit} bytes the host reads there"
        )


def _read_at_most(fd: int, size: int) -> bytes:
    chunks, got = [], 0
    while got < size:
        chunk = os.read(fd, min(size - got, 1 << 20))
        if not chunk:
            break
        chunks.append(chunk)
        got += len(chunk)
    return b"".join(chunks)


def _kind(fd: int, name: str) -> str:
    try:
        return _KINDS.get(stat.S_IFMT(_lstat(fd, name).st_mode), "a file")
    except OSError:
        return "gone"


def _refused(where: str, error: OSError) -> UntrustedFileError:
    if error.errno == errno.ELOOP:
        return UntrustedFileError(f"{where} is a symbolic link: the host follows no link there")
    if error.errno in (errno.EAGAIN, errno.EWOULDBLOCK):
        return UntrustedFileError(f"{where} is held by another process (a lease): it was not read")
    return UntrustedFileError(f"{where} cannot be opened ({os.strerror(error.errno or 0)})")


def _named(root: Path | str, path: str | PurePosixPath) -> str:
    return str(Path(root) / path)
