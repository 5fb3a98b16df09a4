"""Safe output files: every writer of the package goes through :func:`atomic_write`.

A file is written to a fresh temporary file created exclusively (``O_CREAT | O_EXCL |
O_NOFOLLOW``, a random name) in its target folder, fsynced, renamed over the target with
``os.replace`` (which replaces a symlink planted at the target instead of following it) and the
folder fsynced: the file appears whole or not at all, and no existing path is ever opened for
writing. Folders are opened with ``O_NOFOLLOW`` relative to the folder above, so a symlink in
the way is refused, never followed.

The command line wraps each command in an :class:`OutputFolder` (``--out``): an exclusive
``flock`` on the folder for the whole command (a second command on the same folder is refused),
a manifest ``.leaderfollower-manifest.json`` naming every file the command wrote with its
SHA-256 (rewritten after each file, so even an interrupted command leaves one; ``complete`` is
set when the command finished), ``--force`` removing exactly the files of the previous manifest,
and a rollback of the command's own files when writing fails (disk full).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import json
import os
import secrets
import signal
import stat
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, BinaryIO

from leaderfollower.errors import InputError, one_line

MANIFEST = ".leaderfollower-manifest.json"
TEMP_PREFIX = ".lf-"
TEMP_SUFFIX = ".partial"
_DIR_FLAGS = os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC
_FILE_FLAGS = os.O_RDWR | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC
_HASH_CHUNK = 1 << 20

_active: OutputFolder | None = None
_written_in_child: list[Path] | None = None  # see detach_for_child


class OutputError(InputError):
    """An output that cannot be written (a symlink in the way, a file where a folder should be,
    a locked folder, a full disk); exit code 2 like any bad ``--out``."""


def disk_full(error: BaseException) -> bool:
    """Whether ``error`` is a full disk or an exceeded quota."""
    return isinstance(error, OSError) and error.errno in (errno.ENOSPC, errno.EDQUOT)


def _describe_os_error(error: OSError, what: str) -> str:
    if disk_full(error):
        return f"{what}: the disk is full"
    if error.errno == errno.ELOOP:
        return f"{what}: is a symbolic link (refused: outputs never follow symlinks)"
    if error.errno == errno.ENOTDIR:
        return f"{what}: expected a folder, but it is a file or a symbolic link"
    return f"{what}: {error.strerror or type(error).__name__}"


# --- signals: the writes of a file are not cut by Ctrl-C ------------------------------------------


@contextlib.contextmanager
def deferred_signals(
    signals: tuple[int, ...] = (signal.SIGINT, signal.SIGTERM), deliver: bool = True
) -> Iterator[list[int]]:
    """Hold Ctrl-C (and SIGTERM) while the block runs, then deliver the first one once it is done
    (unless ``deliver`` is false: the block has acted on them itself).

    Yields the list of signals received so far; a block may look at it and stop early. Outside
    the main thread (where handlers cannot be installed) this does nothing.
    """
    received: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield received
        return
    previous = {number: signal.getsignal(number) for number in signals}

    def hold(number: int, frame: Any) -> None:
        received.append(number)

    for number in signals:
        signal.signal(number, hold)
    try:
        yield received
    finally:
        for number, handler in previous.items():
            signal.signal(number, handler)
    if received and deliver:
        _deliver(received[0], previous[received[0]])


def _deliver(number: int, handler: Any) -> None:
    """Act on a held signal as its handler before the hold would have."""
    if callable(handler):
        handler(number, None)
    elif handler == signal.SIG_DFL:
        if number == signal.SIGINT:
            raise KeyboardInterrupt
        os.kill(os.getpid(), number)


# --- folders ------------------------------------------------------------------------------------


def _open_dir(name: str, dir_fd: int | None, create: bool, where: str) -> tuple[int, bool]:
    """Open (creating when asked) the folder ``name`` without following a symlink; returns the
    descriptor and whether the folder was created."""
    created = False
    if create:
        try:
            os.mkdir(name, 0o777, dir_fd=dir_fd)
            created = True
        except FileExistsError:
            pass
        except OSError as error:
            raise OutputError(_describe_os_error(error, where)) from None
    try:
        return os.open(name, _DIR_FLAGS, dir_fd=dir_fd), created
    except FileNotFoundError:
        raise OutputError(f"{where}: no such folder") from None
    except OSError as error:
        raise OutputError(_describe_os_error(error, where)) from None


def _walk(path: Path, create: bool) -> tuple[int, list[Path]]:
    """Open ``path`` component by component from ``/`` (or the current folder), never through a
    symlink; returns its descriptor and the folders created on the way."""
    parts = path.parts
    start = "/" if path.is_absolute() else "."
    fd = os.open(start, _DIR_FLAGS & ~os.O_NOFOLLOW)
    created: list[Path] = []
    walked = Path(start)
    try:
        for part in parts[1:] if path.is_absolute() else parts:
            walked = walked / part
            if part in ("", "."):
                continue
            child, made = _open_dir(part, fd, create, str(walked))
            os.close(fd)
            fd = child
            if made:
                created.append(walked)
        return fd, created
    except BaseException:
        os.close(fd)
        raise


def _fsync_dir(fd: int) -> None:
    with contextlib.suppress(OSError):  # some file systems cannot fsync a folder; the rename stands
        os.fsync(fd)


# --- one file -----------------------------------------------------------------------------------


def _temp_file(dir_fd: int, name: str) -> tuple[int, str]:
    """A new file of a random name beside ``name``, created exclusively, never through a symlink."""
    for _ in range(100):
        temp = f"{TEMP_PREFIX}{name[:80]}.{secrets.token_hex(6)}{TEMP_SUFFIX}"
        try:
            return os.open(temp, _FILE_FLAGS, 0o644, dir_fd=dir_fd), temp
        except FileExistsError:
            continue
    raise FileExistsError(errno.EEXIST, "no free temporary name", name)


def _hash_fd(fd: int) -> tuple[str, int]:
    digest = hashlib.sha256()
    size = 0
    os.lseek(fd, 0, os.SEEK_SET)
    while chunk := os.read(fd, _HASH_CHUNK):
        digest.update(chunk)
        size += len(chunk)
    return digest.hexdigest(), size


def _write_at(dir_fd: int, name: str, write: Callable[[BinaryIO], None]) -> tuple[str, int]:
    """Write ``name`` in the folder ``dir_fd`` atomically; returns its SHA-256 and size."""
    # Ctrl-C is held from before the temporary file exists until it is in place or gone: a signal
    # between its creation and the reach of the cleanup would leave it behind.
    with deferred_signals():
        fd, temp = _temp_file(dir_fd, name)
        try:
            with open(fd, "w+b", closefd=False) as stream:
                write(stream)
                stream.flush()
            os.fsync(fd)
            digest = _hash_fd(fd)
            os.close(fd)
            fd = -1
            _check_replaceable(dir_fd, name)
            os.replace(temp, name, src_dir_fd=dir_fd, dst_dir_fd=dir_fd)
            temp = ""
            _fsync_dir(dir_fd)
            return digest
        finally:
            if fd >= 0:
                os.close(fd)
            if temp:
                with contextlib.suppress(OSError):
                    os.unlink(temp, dir_fd=dir_fd)


def _check_replaceable(dir_fd: int, name: str) -> None:
    """A folder at the target is an error (a file or a symlink is replaced, not followed)."""
    try:
        info = os.stat(name, dir_fd=dir_fd, follow_symlinks=False)
    except FileNotFoundError:
        return
    if stat.S_ISDIR(info.st_mode):
        raise IsADirectoryError(errno.EISDIR, "expected a file, found a folder", name)


def atomic_write(path: str | os.PathLike[str], write: Callable[[BinaryIO], None] | bytes) -> Path:
    """Write the file ``path`` whole or not at all, never through a symlink.

    ``write`` is bytes or a function that writes into a binary stream (which it may seek). Inside
    an :class:`OutputFolder` the file is also recorded in its manifest.
    """
    path = Path(path)
    writer = (lambda stream: stream.write(write)) if isinstance(write, (bytes, bytearray)) else write
    if _active is not None:
        relative = _active.relative(path)
        if relative is not None:
            _active.write(relative, writer)
            return path
    fd = os.open(path.parent, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    try:
        with deferred_signals():  # a signal held by the write is delivered once the file is recorded
            _write_at(fd, path.name, writer)
            if _written_in_child is not None:
                _written_in_child.append(Path(os.path.abspath(path)))
    finally:
        os.close(fd)
    return path


def detach_for_child() -> None:
    """In a forked child process: write files without the parent's manifest (its copy would race
    the parent's), remembering their paths for :func:`written_in_child`."""
    global _active, _written_in_child
    _active = None
    _written_in_child = []


def written_in_child() -> list[Path]:
    """The files this (detached) child wrote, for the parent to :func:`adopt`."""
    return list(_written_in_child or [])


def adopt(paths: list[Path]) -> None:
    """Record in the active manifest the files a child process wrote (and renamed into place)."""
    if _active is None:
        return
    for path in paths:
        relative = _active.relative(path)
        if relative is not None:
            _active.record(relative, _active.folder_fd(relative[:-1], create=False))


class StreamedFile:
    """A file written piece by piece (rows of a table) into an exclusive temporary file, renamed
    into place by :meth:`commit`. Each :meth:`append` is written whole or, when the disk fills,
    cut back to the end of the last whole piece, so :meth:`commit` always publishes whole rows."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.flushed = 0  # bytes written whole
        relative = _active.relative(self.path) if _active is not None else None
        folder = _active.folder_fd(relative[:-1]) if _active is not None and relative is not None else None
        self._own_dir = folder is None
        self.dir_fd = folder if folder is not None else os.open(self.path.parent, os.O_RDONLY | os.O_DIRECTORY)
        self.fd, self.temp = _temp_file(self.dir_fd, self.path.name)
        self.failed: OSError | None = None

    def append(self, data: bytes) -> bool:
        """Write ``data`` at the end; False (and nothing of it kept) when the disk is full."""
        if self.failed is not None:
            return False
        view = memoryview(data)
        try:
            while view:
                written = os.write(self.fd, view)
                view = view[written:]
        except OSError as error:
            self.failed = error
            os.ftruncate(self.fd, self.flushed)
            return False
        self.flushed += len(data)
        return True

    def commit(self) -> Path:
        """Publish what was written whole under the final name."""
        try:
            os.fsync(self.fd)
        except OSError as error:  # delayed allocation can fail only here
            self.failed = self.failed or error
        with deferred_signals():
            os.close(self.fd)
            self.fd = -1
            _check_replaceable(self.dir_fd, self.path.name)
            os.replace(self.temp, self.path.name, src_dir_fd=self.dir_fd, dst_dir_fd=self.dir_fd)
            self.temp = ""
            _fsync_dir(self.dir_fd)
            if _active is not None and (relative := _active.relative(self.path)) is not None:
                _active.record(relative, self.dir_fd)
        self.close()
        return self.path

    def close(self) -> None:
        """Drop the temporary file if it was not committed."""
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1
        if self.temp:
            with contextlib.suppress(OSError):
                os.unlink(self.temp, dir_fd=self.dir_fd)
            self.temp = ""
        if self._own_dir and self.dir_fd >= 0:
            os.close(self.dir_fd)
            self.dir_fd = -1


# --- the --out folder of one command ------------------------------------------------------------


class OutputFolder:
    """``--out`` for the duration of one command: locked, its previous results removed with
    ``force``, every file written recorded in the manifest; see the module docstring."""

    def __init__(self, path: str | os.PathLike[str], command: str, force: bool = False) -> None:
        self.path = Path(path)
        self.root = Path(os.path.abspath(self.path))
        self.command = command
        self.force = force
        self.files: dict[str, dict[str, Any]] = {}
        self.folders: list[str] = []
        self.keep_on_error = False
        self._fds: dict[tuple[str, ...], int] = {}
        self._created_root: list[Path] = []

    # context management -----------------------------------------------------------------------
    def __enter__(self) -> OutputFolder:
        global _active
        fd, self._created_root = _walk(self.path, create=True)
        self._fds[()] = fd
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self._close_fds()
            raise OutputError(f"--out: {self.path}: another leaderfollower command is writing into it") from None
        try:
            self._take_over()
        except BaseException:
            self._remove_created_root()
            self._close_fds()
            raise
        _active = self
        return self

    def __exit__(self, kind: type | None, error: BaseException | None, trace: Any) -> None:
        global _active
        _active = None
        try:
            if kind is None:
                self._write_manifest(complete=True)
            elif issubclass(kind, KeyboardInterrupt) or self.keep_on_error:
                with contextlib.suppress(OSError):
                    self._write_manifest(complete=False)
            else:
                self.rollback()
        finally:
            self._close_fds()

    # previous results -------------------------------------------------------------------------
    def _take_over(self) -> None:
        """Refuse a folder holding other files, unless ``force``: then remove the files of the
        previous command's manifest (and its stale temporary files)."""
        fd = self._fds[()]
        entries = [name for name in os.listdir(fd) if not _is_temp(name)]
        if not entries:
            return
        manifest = self._read_manifest()
        if not self.force:
            if manifest is not None:
                what = f"the results of a previous '{manifest.get('command', '?')}'"
            else:
                what = "files not written by leaderfollower"
            raise OutputError(f"--out: {self.path} holds {what}; use another folder or --force to replace them")
        if manifest is not None:
            self._remove_previous(manifest)
        self._remove_stale_temps(())

    def _read_manifest(self) -> dict[str, Any] | None:
        fd = self._fds[()]
        try:
            handle = os.open(MANIFEST, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC, dir_fd=fd)
        except FileNotFoundError:
            return None
        except OSError as error:
            if error.errno == errno.ELOOP:
                return None  # a symlink planted at the manifest's name is no manifest: never read
            raise OutputError(_describe_os_error(error, f"--out: {self.path / MANIFEST}")) from None
        try:
            data = os.read(handle, 64 << 20)
        finally:
            os.close(handle)
        try:
            manifest = json.loads(data.decode("utf-8"))
            files = manifest["files"]
            if not isinstance(files, list) or not isinstance(manifest.get("folders", []), list):
                raise TypeError
        except (ValueError, KeyError, TypeError):
            raise OutputError(f"--out: {self.path / MANIFEST}: not a leaderfollower manifest") from None
        return manifest

    def _remove_previous(self, manifest: dict[str, Any]) -> None:
        """Remove exactly the files the manifest names (each must still hold what was written)."""
        doomed = []
        for entry in manifest["files"]:
            relative = _safe_relative(entry.get("path"))
            if relative is None:
                raise OutputError(f"--out: {self.path / MANIFEST}: names a path outside the folder")
            try:
                folder = self.folder_fd(relative[:-1], create=False)
            except OutputError:
                continue  # its folder is gone, and the file with it
            try:
                info = os.stat(relative[-1], dir_fd=folder, follow_symlinks=False)
            except FileNotFoundError:
                continue
            if not stat.S_ISREG(info.st_mode):
                continue
            handle = os.open(relative[-1], os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC, dir_fd=folder)
            try:
                digest, _ = _hash_fd(handle)
            finally:
                os.close(handle)
            if digest != entry.get("sha256"):
                name = "/".join(relative)
                raise OutputError(
                    f"--force: {self.path / name} changed since leaderfollower wrote it; move it away first"
                )
            doomed.append((folder, relative))
        for folder, relative in doomed:
            os.unlink(relative[-1], dir_fd=folder)
            self._remove_stale_temps(relative[:-1])
        os.unlink(MANIFEST, dir_fd=self._fds[()])
        for name in sorted(manifest.get("folders", []), key=lambda n: -len(str(n).split("/"))):
            relative = _safe_relative(name)
            if relative is None:
                continue
            with contextlib.suppress(OSError, OutputError):
                parent = self.folder_fd(relative[:-1], create=False)
                os.rmdir(relative[-1], dir_fd=parent)
                stale = self._fds.pop(tuple(relative), None)
                if stale is not None:
                    os.close(stale)

    def _remove_stale_temps(self, relative: tuple[str, ...]) -> None:
        fd = self.folder_fd(relative, create=False)
        for name in os.listdir(fd):
            if _is_temp(name):
                with contextlib.suppress(OSError):
                    if stat.S_ISREG(os.stat(name, dir_fd=fd, follow_symlinks=False).st_mode):
                        os.unlink(name, dir_fd=fd)

    # writing ----------------------------------------------------------------------------------
    def relative(self, path: Path) -> tuple[str, ...] | None:
        """``path``'s parts below the root (None when it lies elsewhere)."""
        absolute = Path(os.path.abspath(path))
        try:
            parts = absolute.relative_to(self.root).parts
        except ValueError:
            return None
        return parts if parts else None

    def folder_fd(self, relative: tuple[str, ...] | None, create: bool = True) -> int:
        """The descriptor of the folder ``relative`` below the root (created if asked), opened
        without following symlinks."""
        relative = tuple(relative or ())
        if relative in self._fds:
            return self._fds[relative]
        parent = self.folder_fd(relative[:-1], create)
        where = f"--out: {self.path.joinpath(*relative)}"
        fd, created = _open_dir(relative[-1], parent, create, where)
        self._fds[relative] = fd
        if created:
            self.folders.append("/".join(relative))
        return fd

    def write(self, relative: tuple[str, ...], writer: Callable[[BinaryIO], None]) -> None:
        """Write one file below the root and record it in the manifest."""
        folder = self.folder_fd(relative[:-1])
        with deferred_signals():  # a Ctrl-C held by the write is delivered once the file is recorded
            digest, size = _write_at(folder, relative[-1], writer)
            self._note(relative, digest, size)

    def record(self, relative: tuple[str, ...], folder: int) -> None:
        """Record a file that was renamed into place by another route (a :class:`StreamedFile`)."""
        handle = os.open(relative[-1], os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC, dir_fd=folder)
        try:
            digest, size = _hash_fd(handle)
        finally:
            os.close(handle)
        self._note(relative, digest, size)

    def _note(self, relative: tuple[str, ...], digest: str, size: int) -> None:
        self.files["/".join(relative)] = {"path": "/".join(relative), "sha256": digest, "bytes": size}
        self._write_manifest(complete=False)

    def _write_manifest(self, complete: bool) -> None:
        data = {
            "written_by": "leaderfollower",
            "command": self.command,
            "complete": complete,
            "files": list(self.files.values()),
            "folders": self.folders,
        }
        text = json.dumps(data, indent=1).encode("utf-8")
        _write_at(self._fds[()], MANIFEST, lambda stream: stream.write(text))

    def rollback(self) -> None:
        """Remove every file and folder this command wrote, and its manifest."""
        for name in list(self.files):
            relative = tuple(name.split("/"))
            with contextlib.suppress(OSError, OutputError):
                os.unlink(relative[-1], dir_fd=self.folder_fd(relative[:-1], create=False))
        self.files.clear()
        with contextlib.suppress(OSError):
            os.unlink(MANIFEST, dir_fd=self._fds[()])
        for name in sorted(self.folders, key=lambda n: -len(n.split("/"))):
            relative = tuple(name.split("/"))
            with contextlib.suppress(OSError, OutputError):
                os.rmdir(relative[-1], dir_fd=self.folder_fd(relative[:-1], create=False))
        self._remove_created_root()

    def _remove_created_root(self) -> None:
        for folder in reversed(self._created_root):
            with contextlib.suppress(OSError):
                os.rmdir(folder)

    def _close_fds(self) -> None:
        for fd in self._fds.values():
            with contextlib.suppress(OSError):
                os.close(fd)
        self._fds.clear()


def _is_temp(name: str) -> bool:
    return name.startswith(TEMP_PREFIX) and name.endswith(TEMP_SUFFIX)


def _safe_relative(name: Any) -> tuple[str, ...] | None:
    """The parts of a manifest's relative path, or None if it could leave the folder."""
    if not isinstance(name, str) or not name or name.startswith("/"):
        return None
    parts = tuple(name.split("/"))
    if any(part in ("", ".", "..") for part in parts):
        return None
    return parts


def describe_write_error(error: OSError) -> str:
    """The one line the command line prints for an output that could not be written."""
    target = error.filename if isinstance(error.filename, str) else ""
    return one_line(_describe_os_error(error, f"cannot write the output{' ' + target if target else ''}"))
