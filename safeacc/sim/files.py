"""Bounded, checked reading of the text files a user hands safeacc.

Drive-cycle CSVs, scenario files and configurations are read whole, so each has a stated
size limit, checked before a byte is read; a folder, a device, a binary file or text
that is not UTF-8 is refused with one line naming the file (and the line where there is
one), never a traceback.  Standard library only: the command-line parser uses it.
"""

from __future__ import annotations

from pathlib import Path

MIB = 1024 * 1024


class InputError(ValueError):
    """A file handed to safeacc cannot be used; the message names it and says why."""


def _line_of(data: bytes, offset: int) -> int:
    """The 1-based line number of byte ``offset`` of ``data``."""
    return data.count(b"\n", 0, offset) + 1


def check_file(path: Path, what: str, max_bytes: int) -> int:
    """The size [bytes] of ``path`` if it is a regular file of at most ``max_bytes``;
    :class:`InputError` naming the file and ``what`` it should be otherwise."""
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise InputError(f"{path}: no such file (expected {what})") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot be read ({exc.strerror})") from None
    if path.is_dir():
        raise InputError(f"{path}: is a folder, not {what}")
    if not path.is_file():
        raise InputError(f"{path}: is not a regular file (expected {what})")
    if size > max_bytes:
        raise InputError(
            f"{path}: {size:,} bytes, over the limit of {max_bytes:,} bytes for {what}"
        )
    return size


def read_text(path: str | Path, what: str, max_bytes: int) -> str:
    """The text of ``path``, checked (:func:`check_file`), UTF-8 (a byte-order mark is
    dropped); :class:`InputError` for a binary file or text that is not UTF-8, naming
    the line."""
    path = Path(path)
    check_file(path, what, max_bytes)
    try:
        with path.open("rb") as fh:
            data = fh.read(max_bytes + 1)  # the file may have grown since the check
    except OSError as exc:
        raise InputError(f"{path}: cannot be read ({exc.strerror})") from None
    if len(data) > max_bytes:
        raise InputError(f"{path}: over the limit of {max_bytes:,} bytes for {what}")
    nul = data.find(b"\0")
    if nul >= 0:
        raise InputError(f"{path}:{_line_of(data, nul)}: a binary file (a NUL byte), not {what}")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(
            f"{path}:{_line_of(data, exc.start)}: not UTF-8 text (byte 0x{data[exc.start]:02x}"
            f" at offset {exc.start}), not {what}"
        ) from None


def check_output_folder(path: Path) -> Path:
    """``path`` if it is a folder or does not exist yet; :class:`InputError` if it names
    an existing file (which is left as it is)."""
    if path.exists() and not path.is_dir():
        raise InputError(f"{path}: exists and is not a folder (nothing was written)")
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise InputError(f"{path}: {parent} is not a folder (nothing was written)")
            break
    return path


def check_output_file(path: Path) -> Path:
    """``path`` if a file may be written there: not a folder, in an existing folder."""
    if path.is_dir():
        raise InputError(f"{path}: is a folder, not a file name (nothing was written)")
    if not path.parent.is_dir():
        raise InputError(f"{path}: the folder {path.parent} does not exist (nothing was written)")
    return path
