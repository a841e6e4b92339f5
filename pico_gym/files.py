"""Output files that never lose work: checked before the work, written atomically, locked, hashed.

* [`check_output_path`][pico_gym.files.check_output_path]: before a long job starts, check that its output can be written (right
  extension, the folder writable, an existing file only replaced when asked), so a read-only folder or a
  typo fails in a second, not after the work.
* [`atomic_write`][pico_gym.files.atomic_write]: write to a temporary file beside the target (``.<name>.<pid>-<random>.tmp``),
  fsync, then rename it into place, so a reader never sees half a file. Temporaries left by a writer
  that was killed (its pid is gone, or the file has not changed for `STALE_AFTER_S`) are removed
  by the next write of the same target. ``overwrite=False`` never replaces a file that appeared meanwhile.
* [`OutputLock`][pico_gym.files.OutputLock]: one writer per target (``flock`` on ``.<name>.lock`` beside it, released by the
  kernel if the holder dies; the next writer removes the leftover file; a lock of an orphaned worker whose
  sweep has ended is waited for, not refused).
* [`fallback_path`][pico_gym.files.fallback_path]: where work whose final write failed is kept instead (the system temp folder).
* [`sha256_file`][pico_gym.files.sha256_file]: the content hash a run records of its dataset.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import secrets
import shutil
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, BinaryIO

__all__ = [
    "ORPHAN_WAIT_S",
    "STALE_AFTER_S",
    "OutputError",
    "OutputLock",
    "atomic_write_json",
    "atomic_write",
    "check_output_path",
    "check_writable_folder",
    "clean_stale_temporaries",
    "fallback_path",
    "sha256_file",
]

#: a temporary file untouched for this long is stale whatever its writer's pid says (pid reuse, other hosts)
STALE_AFTER_S = 3600.0
#: how long a lock held by an orphaned worker (its owner, a sweep, has ended) is waited for before it is an error
ORPHAN_WAIT_S = 15.0


class OutputError(OSError):
    """An output file cannot be written (the message names the file, the reason and what to do)."""


def _temporary_name(target: Path) -> Path:
    """``.<name>.<pid>-<random>.tmp`` beside ``target``: the pid says whether its writer is still alive."""
    return target.parent / f".{target.name}.{os.getpid()}-{secrets.token_hex(4)}.tmp"


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def clean_stale_temporaries(target: str | os.PathLike) -> list[Path]:
    """Remove the temporary files of ``target`` left by killed writers; returns the removed paths.

    A temporary (``.<name>.*.tmp``) is stale when the pid in its name is not a live process, or when
    it has not been modified for `STALE_AFTER_S` seconds (also the rule for names without a pid,
    written by older versions). Live writers' temporaries are left alone.
    """
    target = Path(target)
    prefix = f".{target.name}."
    removed = []
    try:
        entries = list(os.scandir(target.parent))
    except OSError:
        return removed
    now = time.time()
    for entry in entries:
        name = entry.name
        if not (name.startswith(prefix) and name.endswith(".tmp")):
            continue
        tag = name[len(prefix) : -len(".tmp")]
        pid_text = tag.split("-", 1)[0]
        try:
            age = now - entry.stat(follow_symlinks=False).st_mtime
        except OSError:
            continue
        pid = int(pid_text) if pid_text.isdigit() and "-" in tag else None
        if age > STALE_AFTER_S or (pid is not None and pid != os.getpid() and not _pid_alive(pid)):
            try:
                os.unlink(entry.path)
                removed.append(Path(entry.path))
            except OSError:
                pass
    return removed


def _existing_ancestor(folder: Path) -> Path:
    folder = folder.absolute()
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    return folder


def check_output_path(
    path: str | os.PathLike,
    suffixes: Sequence[str] = (),
    overwrite: bool = False,
    what: str = "output",
    option: str = "--out",
) -> Path:
    """Check, before the work, that ``path`` can be written; returns it as a ``Path``.

    Raises [`OutputError`][pico_gym.files.OutputError] (an ``OSError``) naming the file when its extension is not one of
    ``suffixes``, it is a folder, it exists and ``overwrite`` is False, or its folder (or the nearest
    existing folder above it, which would be created) does not accept a new file (read-only, immutable,
    not a folder). The write test creates and removes a temporary file there.
    """
    path = Path(path)
    if suffixes and path.suffix.lower() not in suffixes:
        raise OutputError(f"{option} {str(path)!r}: a {what} file must end in {' or '.join(suffixes)}")
    if path.is_dir():
        raise OutputError(
            f"{option} {str(path)!r} is a folder; give a file name ending in {' or '.join(suffixes) or 'an extension'}"
        )
    if path.exists() and not overwrite:
        raise OutputError(f"{option} {str(path)!r} exists; pass --overwrite to replace it, or pick another name")
    check_writable_folder(path.parent, f"{what} {str(path)!r}", option)
    return path


def check_writable_folder(folder: str | os.PathLike, what: str = "output", option: str = "--out") -> Path:
    """Check that ``folder`` (or, if it does not exist yet, the nearest existing folder above it) accepts a
    new file, by creating and removing one; raises [`OutputError`][pico_gym.files.OutputError] naming ``what`` otherwise."""
    folder = Path(folder)
    existing = _existing_ancestor(folder)
    if not existing.is_dir():
        raise OutputError(f"cannot write {what}: {str(existing)!r} is not a folder")
    probe = _temporary_name(existing / ".write-check")
    try:
        fd = os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except OSError as exc:
        raise OutputError(
            f"cannot write {what}: folder {str(existing)!r} does not accept new files ({exc.strerror}); pick another {option}"
        ) from None
    os.close(fd)
    os.unlink(probe)
    return folder


def check_free_space(folder: str | os.PathLike, needed_bytes: int, what: str = "output", option: str = "--out") -> None:
    """Raise [`OutputError`][pico_gym.files.OutputError] when the file system of ``folder`` (or its nearest existing parent) has less
    than ``needed_bytes`` free: checked before the work, from an upper-bound estimate of what it will write."""
    existing = _existing_ancestor(Path(folder))
    free = shutil.disk_usage(existing).free
    if free < needed_bytes:
        raise OutputError(
            f"cannot write {what}: it needs up to {needed_bytes / 1e6:.1f} MB and {str(existing)!r} has {free / 1e6:.1f} MB free; "
            f"free some space, pick another {option} or ask for fewer episodes"
        )


def atomic_write(
    target: str | os.PathLike, write: Callable[[BinaryIO], None], overwrite: bool = True, mode: int = 0o666
) -> Path:
    """Write ``target`` through ``write(file object)`` into a temporary file, fsync it and rename it into place.

    The file object is opened ``w+b`` (``write`` may read back what it wrote, e.g. to hash it).

    Stale temporaries of the same target ([`clean_stale_temporaries`][pico_gym.files.clean_stale_temporaries]) are removed first. With
    ``overwrite=False`` the rename never replaces an existing file (a hard link, which fails if the target
    exists): ``FileExistsError``. ``mode`` is masked by the umask. On any failure the temporary is removed
    and the target is untouched.
    """
    target = Path(target)
    if not overwrite and os.path.lexists(target):
        raise FileExistsError(f"{str(target)!r} exists; pass --overwrite to replace it")
    target.parent.mkdir(parents=True, exist_ok=True)
    clean_stale_temporaries(target)
    tmp = _temporary_name(target)
    fd = os.open(tmp, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        with os.fdopen(fd, "w+b") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, mode & ~umask)
        if overwrite:
            os.replace(tmp, target)
        else:
            try:
                os.link(tmp, target)
            except FileExistsError:
                raise FileExistsError(
                    f"{str(target)!r} appeared while it was being written (another writer?); pass --overwrite to replace it"
                ) from None
            os.unlink(tmp)
    except BaseException:
        if os.path.lexists(tmp):
            os.unlink(tmp)
        raise
    return target


def atomic_write_json(target: str | os.PathLike, data: Any, indent: int = 2, sort_keys: bool = True) -> Path:
    """Write ``data`` as JSON text (``indent``, a final newline) with [`atomic_write`][pico_gym.files.atomic_write]."""
    text = json.dumps(data, indent=indent, sort_keys=sort_keys) + "\n"
    return atomic_write(target, lambda fh: fh.write(text.encode()))


def fallback_path(target: str | os.PathLike) -> Path:
    """A fresh file in the system temp folder for work whose write to ``target`` failed (same extension)."""
    target = Path(target)
    fd, name = tempfile.mkstemp(
        prefix=f"{target.stem or 'output'}.{time.strftime('%Y%m%d-%H%M%S')}.",
        suffix=target.suffix,
        dir=tempfile.gettempdir(),
    )
    os.close(fd)
    return Path(name)


def sha256_file(path: str | os.PathLike, chunk: int = 1 << 20) -> str:
    """Hex sha256 of a file's bytes (read in 1 MiB chunks)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(chunk):
            h.update(block)
    return h.hexdigest()


class OutputLock:
    """Exclusive right to write ``target`` while held: ``with OutputLock(path): ...work...; write``.

    An ``flock`` on ``.<name>.lock`` beside the target (the folder is created). A second holder fails at
    once with [`OutputError`][pico_gym.files.OutputError] naming the holder's pid and ``advice``. If the holder is killed the kernel drops the
    lock; the next holder reuses the leftover file and removes it on release.

    ``owner``: the process whose end frees the lock too (default: the holder itself). A worker of a sweep
    names the sweep: its lock file then says ``<holder pid> <owner pid>``, and a lock whose owner has ended
    while its holder still runs (an orphaned worker, which dies with its sweep) is waited for up to
    `ORPHAN_WAIT_S` seconds instead of being refused at once; past that the error names the orphan to kill.
    """

    def __init__(
        self,
        target: str | os.PathLike,
        advice: str = "wait for it to finish or pick another --out",
        owner: int | None = None,
    ):
        self.target = Path(target)
        self.path = self.target.parent / f".{self.target.name}.lock"
        self.advice = advice
        self.owner = owner
        self._fd: int | None = None

    def _holder(self, fd: int) -> tuple[str, int | None]:
        """(the holder's pid as written, its owner's pid or None) from a busy lock file."""
        text = os.pread(fd, 64, 0).decode(errors="replace").split()
        owner = int(text[1]) if len(text) > 1 and text[1].isdigit() else None
        return (text[0] if text else "?"), owner

    def _wait_for_orphan(self, fd: int) -> bool:
        """The lock is busy: if its owner has ended, wait (up to ORPHAN_WAIT_S) for the orphaned holder to die; True once locked."""
        holder, owner = self._holder(fd)
        if owner is None or str(owner) == holder or _pid_alive(owner):
            return False
        deadline = time.monotonic() + ORPHAN_WAIT_S
        while time.monotonic() < deadline:
            time.sleep(0.1)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                return True
            except BlockingIOError:
                continue
        return False

    def acquire(self) -> OutputLock:
        self.target.parent.mkdir(parents=True, exist_ok=True)
        for _ in range(10):
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                if not self._wait_for_orphan(fd):
                    holder, owner = self._holder(fd)
                    os.close(fd)
                    orphan = (
                        f", a worker of process {owner}, which has ended: it should have ended with it; kill {holder}"
                        if owner is not None and str(owner) != holder and not _pid_alive(owner)
                        else ""
                    )
                    raise OutputError(
                        f"{str(self.target)!r} is being written by another process (pid {holder}{orphan}, lock {str(self.path)!r}); {self.advice}"
                    ) from None
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if same:  # not a file its previous holder removed while we opened it
                os.ftruncate(fd, 0)
                os.pwrite(fd, f"{os.getpid()} {self.owner if self.owner is not None else os.getpid()}\n".encode(), 0)
                self._fd = fd
                return self
            os.close(fd)
        raise OutputError(f"could not lock {str(self.path)!r} (it keeps being replaced)")

    def release(self) -> None:
        if self._fd is None:
            return
        try:
            os.unlink(self.path)
        except FileNotFoundError:
            pass
        fcntl.flock(self._fd, fcntl.LOCK_UN)
        os.close(self._fd)
        self._fd = None

    def __enter__(self) -> OutputLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
