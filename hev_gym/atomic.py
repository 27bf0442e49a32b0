"""Writing result files so that none is ever half written, and none of a user's is destroyed.

Every file hev-gym writes as a result goes through :func:`atomic_write` (or, for a file a
library writes itself, :func:`atomic_replace`): the data goes to a temporary file beside the
target (``.<name>.tmp-<pid>``, the pattern a resumed sweep cleans up), which is then renamed
over it. A reader sees the old file or the complete new one; a write that fails (a full disk,
Ctrl-C) leaves no temporary file behind.

**Ownership.** Each directory hev-gym writes into holds a manifest, ``.hev-gym-outputs``: one
line per file hev-gym wrote there, with the file's inode, size and modification time (and
``/created-by <owner>`` when hev-gym created the directory). A file that is present but not
in its directory's manifest as written — another file of that name, or one the user has
since edited — is the user's: hev-gym never overwrites it (:class:`OutputError`, one line at
the CLI) and never removes it (:func:`remove_output` removes only its own). An entry is added
only after its file has been renamed into place, so a failed write claims nothing. A manifest
vouches for nothing unless it is whole: an empty one, or one whose last line is cut short, is
refused like any file of that name that is not hev-gym's manifest.
"""

from __future__ import annotations

import errno
import os
import stat
from collections.abc import Callable, Collection, Iterable
from pathlib import Path

from hev_gym.errors import HevGymError

__all__ = [
    "MANIFEST",
    "OutputError",
    "atomic_replace",
    "atomic_write",
    "check_outputs",
    "created_by",
    "output_dir",
    "owned",
    "owned_in",
    "remove_output",
    "remove_owned_tree",
    "temporary_name",
]

#: the manifest of the files hev-gym wrote in a directory
MANIFEST = ".hev-gym-outputs"
_CREATED = "/created-by "


class OutputError(HevGymError):
    """An output would overwrite or remove a file hev-gym did not write, or --out is unusable."""


def temporary_name(path: str | os.PathLike[str]) -> Path:
    """The temporary file :func:`atomic_write` uses for ``path``."""
    path = Path(path)
    return path.with_name(f".{path.name}.tmp-{os.getpid()}")


_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISLNK, "a symbolic link"),
          (stat.S_ISFIFO, "a FIFO"), (stat.S_ISSOCK, "a socket"),
          (stat.S_ISCHR, "a device"), (stat.S_ISBLK, "a device"))


def _not_ours(path: Path, why: str) -> OutputError:
    return OutputError(f"{path} is not hev-gym's manifest of the files it wrote ({why}); move "
                       "it away or choose another --out")


def _check_kind(path: Path, mode: int) -> None:
    """Refuse a manifest that is not a regular file: a FIFO would block its reader or writer,
    a symbolic link lead out of the directory, a directory fail only once outputs exist."""
    if not stat.S_ISREG(mode):
        kind = next((k for test, k in _KINDS if test(mode)), "a special file")
        raise _not_ours(path, f"it is {kind}, not a regular file")


def _open_manifest(directory: Path, flags: int) -> int | None:
    """A descriptor of ``directory``'s manifest, checked to be a regular file; None if there
    is none and ``flags`` do not create it. Never follows a symbolic link, never blocks."""
    path = directory / MANIFEST
    creating = bool(flags & os.O_CREAT)
    try:
        _check_kind(path, os.lstat(path).st_mode)
    except (FileNotFoundError, NotADirectoryError):
        if not creating:
            return None
    try:
        fd = os.open(path, flags | os.O_NOFOLLOW | os.O_NONBLOCK, 0o644)
    except OSError as exc:
        if not creating and isinstance(exc, (FileNotFoundError, NotADirectoryError)):
            return None  # (removed since the lstat)
        # (a symbolic link put there since the lstat, or no permission)
        raise OutputError(f"cannot open {path}: {exc.strerror or exc}") from None
    try:
        _check_kind(path, os.fstat(fd).st_mode)  # (replaced since the lstat)
    except OutputError:
        os.close(fd)
        raise
    return fd


def _is_entry(line: str) -> bool:
    """A line as :func:`_record` writes it: the creator, or a file's name, inode, size and
    modification time."""
    if line.startswith(_CREATED):
        return True
    fields = line.rsplit("\t", 3)
    return len(fields) == 4 and fields[0] != "" and \
        all(f.removeprefix("-").isdigit() for f in fields[1:])


def _entries(directory: Path) -> list[str]:
    """The lines of ``directory``'s manifest ([] if it has none); a manifest that is not a
    regular file, or not in the manifest's format (a user's file of that name), is refused
    (:class:`OutputError`), so hev-gym never trusts, nor appends to, someone else's file.

    hev-gym never leaves a manifest empty (:func:`remove_output` removes it with its last
    entry) and writes each entry whole, newline included: an empty manifest (a user's, e.g.
    touched) or one whose last line is cut short (a crash, a full disk) is refused too."""
    fd = _open_manifest(directory, os.O_RDONLY)
    if fd is None:
        return []
    chunks = []
    try:
        while chunk := os.read(fd, 1 << 20):
            chunks.append(chunk)
    finally:
        os.close(fd)
    path = directory / MANIFEST
    try:
        text = b"".join(chunks).decode("utf-8")
    except UnicodeDecodeError:
        raise _not_ours(path, "it is not UTF-8 text") from None
    if not text:
        raise _not_ours(path, "it is empty")
    lines = text.split("\n")
    whole = lines[-1] == ""  # (every entry ends with a newline)
    if whole:
        lines.pop()
    for n, line in enumerate(lines, 1):
        if not _is_entry(line):
            raise _not_ours(path, f"line {n} is not an entry of it")
    if not whole:  # (its last entry may be another's cut short: it vouches for nothing)
        raise _not_ours(path, "its last line is cut short")
    return lines


def _record(directory: Path, line: str) -> None:
    data = (line + "\n").encode("utf-8")
    if _create_manifest(directory, data):
        return
    # O_APPEND: concurrent writers (a sweep's worker processes) never lose each other's line
    fd = _open_manifest(directory, os.O_WRONLY | os.O_CREAT | os.O_APPEND)
    assert fd is not None
    try:
        _write_whole(fd, data, directory / MANIFEST)
    finally:
        os.close(fd)


def _write_whole(fd: int, data: bytes, path: Path) -> None:
    """One ``os.write`` of ``data`` (an entry: with O_APPEND, in one piece beside other
    processes' entries), an OSError if it wrote less (a full disk)."""
    if os.write(fd, data) != len(data):
        raise OSError(errno.ENOSPC, "wrote part of an entry only (is the disk full?)",
                      str(path))


def _create_manifest(directory: Path, data: bytes) -> bool:
    """Put a new manifest holding ``data`` in place at once (written aside, then hard-linked),
    so that another process never reads it empty (which :func:`_entries` refuses); False if
    ``directory`` has a manifest already, or its file system has no hard links (then the
    entry is appended, creating the manifest, as :func:`_record` does otherwise)."""
    path = directory / MANIFEST
    if os.path.lexists(path):
        return False
    tmp = temporary_name(path)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW, 0o644)
    try:
        try:
            _write_whole(fd, data, path)
        finally:
            os.close(fd)
        os.link(tmp, path)  # (fails if another process created it meanwhile: append then)
        return True
    except FileExistsError:
        return False
    except OSError as exc:
        if exc.errno in (errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP, errno.ENOSYS,
                         errno.EXDEV):  # (vfat, some network and FUSE file systems)
            return False
        raise
    finally:
        tmp.unlink(missing_ok=True)


def _stamp(path: Path) -> str:
    st = os.lstat(path)
    return f"{path.name}\t{st.st_ino}\t{st.st_size}\t{st.st_mtime_ns}"


def owned(path: str | os.PathLike[str]) -> bool:
    """True if hev-gym wrote the file ``path`` as it is now (its directory's manifest lists
    its name, inode and modification time)."""
    return owned_in(Path(path).parent)(path)


def owned_in(directory: str | os.PathLike[str]) -> Callable[[str | os.PathLike[str]], bool]:
    """:func:`owned` for many files of ``directory``: its manifest read once, now."""
    entries = set(_entries(Path(directory)))
    return lambda path: _owned(Path(path), entries)


def _owned(path: Path, entries: Collection[str]) -> bool:
    try:
        stamp = _stamp(path)
    except OSError:
        return False
    return stamp in entries


def created_by(directory: str | os.PathLike[str]) -> str | None:
    """Who created ``directory`` (the ``owner`` given to :func:`output_dir`), or None."""
    for line in _entries(Path(directory)):
        if line.startswith(_CREATED):
            return line[len(_CREATED):]
    return None


def _refuse(path: Path) -> OutputError:
    names = {e.split("\t")[0] for e in _entries(path.parent)}
    why = ("it was changed or replaced after hev-gym wrote it" if path.name in names
           else f"hev-gym did not write it (it is not in {path.parent / MANIFEST})")
    return OutputError(f"refusing to overwrite {path}: {why}; move it away or choose another "
                       "--out")


def check_outputs(directory: str | os.PathLike[str], names: Iterable[str]) -> None:
    """Raise :class:`OutputError` if any of ``names`` in ``directory`` is a user's file.

    Called before a long run starts, so a refusal does not come at its end."""
    for name in names:
        _claim(Path(directory) / name)


def output_dir(path: str | os.PathLike[str], owner: str = "hev-gym",
               option: str = "--out") -> Path:
    """Make (or accept) the output directory ``path``; return it.

    A directory that does not exist or is empty is recorded as created by ``owner``. A path
    that is a file (or under one) is refused with a one-line :class:`OutputError`."""
    if not str(path).strip():  # Path("") would be the working directory
        raise OutputError(f"{option} is empty; give a directory (it is created if missing)")
    path = Path(path)
    for p in (path, *path.parents):
        if os.path.lexists(p) and not p.is_dir():
            raise OutputError(f"{option} {path}: {p} is a file, not a directory; give a "
                              "directory (it is created if missing)")
    _entries(path)  # a manifest that is not hev-gym's: refused before anything is written
    fresh = not path.exists() or not any(path.iterdir())
    path.mkdir(parents=True, exist_ok=True)
    if fresh:
        _record(path, _CREATED + owner)
    return path


def _claim(path: Path) -> None:
    entries = _entries(path.parent)  # (a manifest not hev-gym's: refused before writing)
    if os.path.lexists(path) and not _owned(path, entries):
        raise _refuse(path)


def _done(path: Path) -> None:
    _record(path.parent, _stamp(path))


def atomic_replace(tmp: str | os.PathLike[str], path: str | os.PathLike[str]) -> None:
    """Rename the finished temporary file ``tmp`` over ``path`` (a file hev-gym owns or a new
    one) and record it in the manifest; ``tmp`` is removed if that fails."""
    tmp, path = Path(tmp), Path(path)
    try:
        _claim(path)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    _done(path)


def atomic_write(path: str | os.PathLike[str], data: str | bytes) -> None:
    """Write ``data`` (text as UTF-8, or bytes) to ``path`` atomically.

    Refuses (:class:`OutputError`) to overwrite a file hev-gym did not write."""
    path = Path(path)
    _claim(path)
    tmp = temporary_name(path)
    try:
        if isinstance(data, bytes):
            tmp.write_bytes(data)
        else:
            tmp.write_text(data, encoding="utf-8")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    _done(path)


def remove_output(path: str | os.PathLike[str]) -> bool:
    """Remove ``path`` if hev-gym wrote it (and drop it from the manifest); a user's file, or
    none, is left alone. Returns True if a file was removed."""
    path = Path(path)
    if not owned(path):
        return False
    path.unlink()
    keep = [e for e in _entries(path.parent) if e.split("\t")[0] != path.name]
    if not keep:  # (an empty manifest would be refused: it cannot be told from a user's)
        (path.parent / MANIFEST).unlink(missing_ok=True)
        return True
    tmp = temporary_name(path.parent / MANIFEST)
    try:
        tmp.write_text("".join(e + "\n" for e in keep), encoding="utf-8")
        os.replace(tmp, path.parent / MANIFEST)
    finally:
        tmp.unlink(missing_ok=True)
    return True


def remove_owned_tree(directory: str | os.PathLike[str]) -> list[Path]:
    """Remove every file hev-gym wrote under ``directory`` and the directories left empty;
    return what remains (the user's files, which are never removed)."""
    directory = Path(directory)
    _entries(directory)  # (a manifest not hev-gym's: refused before anything is removed)
    left: list[Path] = []
    for sub in sorted(p for p in directory.iterdir()
                      if p.name != MANIFEST and p.is_dir() and not p.is_symlink()):
        left += remove_owned_tree(sub)
    for p in sorted(directory.iterdir()):
        if p.name == MANIFEST or (p.is_dir() and not p.is_symlink()):
            continue
        if not remove_output(p):
            left.append(p)
    if not left and not [p for p in directory.iterdir() if p.name != MANIFEST]:
        (directory / MANIFEST).unlink(missing_ok=True)
        directory.rmdir()
    return left
