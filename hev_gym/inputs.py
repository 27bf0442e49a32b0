"""Opening the files a user gives (parameter, powertrain, hyper-parameter, engine-map and
cycle files): bounded, regular files only.

One rule for every reader: the path must name a regular file (a FIFO, a device such as
``/dev/zero``, a socket or a directory is refused without being read, so nothing hangs and
nothing is read without end), no larger than the reader's limit. Each refusal is one line
naming the file and saying what is valid, raised as the reader's own error type.
"""

from __future__ import annotations

import os
import stat
from typing import BinaryIO

from hev_gym.errors import shorten

__all__ = ["MAX_TEXT_FILE_BYTES", "check_name", "open_input", "read_text_input"]

#: the largest parameter, powertrain or hyper-parameter TOML file read (1 MiB: the shipped
#: ones are under 2 kB)
MAX_TEXT_FILE_BYTES = 1 << 20


def _kind(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def _a(what: str) -> str:
    return f"{'an' if what[:1].lower() in 'aeiou' else 'a'} {what}"


def _size(n: int) -> str:
    return f"{n / 2**20:g} MiB" if n >= 2**20 else f"{n / 1024:g} KiB"


def check_name(path: str | os.PathLike[str], what: str, error: type[Exception]) -> str:
    """``path`` as a string; ``error`` if it is empty (before ``Path("")``, the working
    directory, can stand in for it)."""
    label = str(path)
    if not label.strip():
        raise error(f"the {what} name is empty; give the path of a file")
    return label


def open_input(path: str | os.PathLike[str], what: str, error: type[Exception],
               max_bytes: int, too_large_hint: str = "") -> BinaryIO:
    """Open ``path`` for reading in binary; raise ``error`` (one line) unless it is a regular
    file of at most ``max_bytes``. ``what`` names the file in messages ("parameter file");
    ``too_large_hint`` ends the message of a file over the limit ("; split the trace")."""
    label = shorten(check_name(path, what, error))  # (as messages show it)
    try:
        # O_NONBLOCK: opening a FIFO does not wait for a writer; fstat then refuses it
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise error(f"{what} not found: {label}") from None
    except IsADirectoryError:
        raise error(f"{label} is a directory, not {_a(what)}; give the path of a file") from None
    except OSError as exc:
        raise error(f"cannot read {what} {label}: {exc.strerror or exc}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise error(f"{label} is {_kind(st.st_mode)}, not {_a(what)}; give the path of a "
                        "regular file")
        if st.st_size > max_bytes:
            raise error(f"{label}: the file is {st.st_size / 1e6:.1f} MB, larger than the "
                        f"{_size(max_bytes)} {_a(what)} may be{too_large_hint}")
        os.set_blocking(fd, True)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_text_input(path: str | os.PathLike[str], what: str, error: type[Exception],
                    max_bytes: int = MAX_TEXT_FILE_BYTES) -> str:
    """The text of a small UTF-8 file, checked as :func:`open_input` checks it. A byte-order
    mark is dropped and classic-Mac CR-only line endings become LF."""
    with open_input(path, what, error, max_bytes) as f:
        raw = f.read(max_bytes + 1)
    if len(raw) > max_bytes:  # grew while being read
        raise error(f"{path}: larger than the {_size(max_bytes)} {_a(what)} may be")
    if raw.startswith((b"\xff\xfe", b"\xfe\xff")):
        raise error(f"{what} {path} is UTF-16 text, not UTF-8; save it as UTF-8")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise error(f"{what} {path} is not UTF-8 text (undecodable byte 0x{raw[exc.start]:02x}"
                    f" at offset {exc.start}); save it as UTF-8") from None
    if "\r" in text and "\n" not in text:
        text = text.replace("\r", "\n")
    return text

