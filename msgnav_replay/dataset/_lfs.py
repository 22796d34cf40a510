"""Git LFS pointers standing where an input file should be (shared/formats/git-lfs-pointer.md).

A clone made without ``git lfs pull`` holds, under the real file's name, a text file of at most 1024 bytes
that starts ``version https://git-lfs.github.com/spec/v1`` (older: ``version https://hawser...``) and
names the real file's size (``size N``). Every reader asks :func:`reject_lfs_pointer` before it parses a
file, so such a file is named as what it is rather than as a broken GLB, PLY, gzip or image.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

from ._types import DatasetError

LFS_POINTER_MAX_BYTES = 1024
"""A pointer file is never larger than this (Git LFS specification v1)."""
LFS_POINTER_PREFIXES = (b"version https://git-lfs", b"version https://hawser")
"""How a pointer file begins."""


class LFSPointerError(DatasetError):
    """An input file that is a Git LFS pointer, not the file itself."""

    def __init__(self, file: str | Path, real_size: int | None):
        self.real_size = real_size
        size = "size unknown" if real_size is None else f"{real_size} bytes"
        super().__init__(file, f"is a Git LFS pointer ({size}), not the file itself")

    def describe(self) -> str:
        """``FILE is a Git LFS pointer (N bytes), not the file itself: run `git lfs pull` ...`` where N is
        the size of the missing file as the pointer gives it."""
        return f"{self.file} {self.message}: run `git lfs pull` where it was cloned"


def lfs_pointer_size(path: str | Path) -> int | None:
    """None unless ``path`` is a Git LFS pointer file; for a pointer, the real file's size in bytes from
    its ``size`` line, or -1 when that line is missing or not a number. Reads at most 1 KiB."""
    try:
        if os.path.getsize(path) > LFS_POINTER_MAX_BYTES:
            return None
        with open(path, "rb") as stream:
            head = stream.read(LFS_POINTER_MAX_BYTES)
    except OSError:
        return None  # a missing or unreadable file is its reader's to report
    if not head.startswith(LFS_POINTER_PREFIXES):
        return None
    for line in head.splitlines():
        key, _, value = line.strip().partition(b" ")
        if key == b"size":
            return int(value) if value.isdigit() else -1
    return -1


def lfs_pointer_error(path: str | Path) -> LFSPointerError | None:
    """The :class:`LFSPointerError` naming ``path`` when it is a Git LFS pointer file, else None."""
    size = lfs_pointer_size(path)
    return None if size is None else LFSPointerError(path, None if size < 0 else size)


def reject_lfs_pointer(path: str | Path) -> None:
    """Raise :class:`LFSPointerError` when ``path`` is a Git LFS pointer file."""
    if error := lfs_pointer_error(path):
        raise error


def reject_lfs_pointers(paths: Iterable[str | Path]) -> None:
    """:func:`reject_lfs_pointer` for each of ``paths``, in order (the first pointer raises)."""
    for path in paths:
        reject_lfs_pointer(path)


def files_under(root: Path) -> list[Path]:
    """``root`` itself when it is a file, else every file below it, sorted."""
    if root.is_file():
        return [root]
    return sorted(path for path in root.rglob("*") if path.is_file())
