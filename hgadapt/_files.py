"""Writing results without losing them: atomic replacement and output folders checked first.

A result file is written to a temporary file in the same folder, then renamed
over the target (``os.replace``), so a reader (or a crash) sees the old file or
the new one, never half of one.  JSON is strict (RFC 8259): a value that is not
a finite number (NaN, inf) is written as ``null``.
"""

from __future__ import annotations

import contextlib
import json
import math
import os

from .errors import HgadaptError

__all__ = ["atomic_path", "write_json", "write_text", "strict_json", "out_dir", "out_file"]


@contextlib.contextmanager
def atomic_path(path):
    """A temporary path beside ``path`` (same extension) that replaces ``path`` when the block succeeds."""
    folder, base = os.path.split(os.path.abspath(path))
    root, ext = os.path.splitext(base)
    tmp = os.path.join(folder, f".{root}.{os.getpid()}.tmp{ext}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def strict_json(v):
    """A copy of ``v`` in which every non-finite float (NaN, inf, numpy's too) is None."""
    if isinstance(v, float) or type(v).__name__ in ("float64", "float32"):
        return float(v) if math.isfinite(v) else None
    if isinstance(v, dict):
        return {k: strict_json(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [strict_json(x) for x in v]
    return v


def _default(v):
    """Numbers numpy hands out, as plain JSON; anything else as its text."""
    if hasattr(v, "tolist"):
        return strict_json(v.tolist())
    return str(v)


def write_json(path, data, default=_default):
    """Strict JSON (non-finite numbers as ``null``) to ``path``, atomically, indented, newline-terminated."""
    text = json.dumps(strict_json(data), indent=2, default=default, allow_nan=False)
    write_text(path, text + "\n")


def write_text(path, text):
    """``text`` to the file ``path``, atomically."""
    with atomic_path(path) as tmp:
        with open(tmp, "w", newline="") as fh:
            fh.write(text)


def out_dir(path, option="--out"):
    """Create the output folder ``path`` (refused, naming the option, when it is a file or cannot be made)."""
    if os.path.exists(path) and not os.path.isdir(path):
        raise HgadaptError(f"{option} {path}: is a file, not a folder; name a folder")
    try:
        os.makedirs(path, exist_ok=True)
    except OSError as exc:
        raise HgadaptError(f"{option} {path}: cannot create the folder ({exc.strerror})") from None
    return path


def out_file(path, option="--out"):
    """Check that the file ``path`` can be written: its folder exists and it is not a folder itself."""
    if os.path.isdir(path):
        raise HgadaptError(f"{option} {path}: is a folder; name a file")
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise HgadaptError(f"{option} {path}: the folder {os.path.dirname(path) or '.'} does not exist")
    if not os.access(folder, os.W_OK):
        raise HgadaptError(f"{option} {path}: the folder {os.path.dirname(path) or '.'} is not writable")
    return path
