"""Whole-file replacement, so a run killed mid-write leaves the previous file intact.

The files a run or benchmark replaces in place (config, results, buffers, goal images,
demos, JSON records, the checkpoint pointer) go through here; a checkpoint's own files sit
in a new directory that only the pointer, moved last, makes current. The new contents are
written next to the target and moved over it in one `os.replace`; a writer that fails
leaves no partial file behind and the old one untouched.
"""

from __future__ import annotations

import os
import pathlib
from typing import Callable


def replace_with(path, write: Callable[[pathlib.Path], object]) -> pathlib.Path:
    """Call `write(tmp)` on a sibling temporary path with `path`'s suffix (numpy's savez
    would otherwise append `.npz`), then move it over `path`."""
    path = pathlib.Path(path)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def write_text(path, text: str) -> pathlib.Path:
    return replace_with(path, lambda tmp: tmp.write_text(text))
