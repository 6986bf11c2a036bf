"""Atomic file writing: a file is either absent or complete, never half-written.

Every command writes through these helpers (write to a temporary file in the same folder, fsync,
``os.replace``), so a kill in the middle leaves no corrupt output behind.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

__all__ = [
    "atomic_open",
    "atomic_write_bytes",
    "atomic_write_text",
    "default_file_mode",
    "json_default",
    "json_dumps",
    "json_finite",
    "read_json",
]


def default_file_mode() -> int:
    """The mode a plain ``open(path, "w")`` would give (0o666 less the umask); mkstemp gives 0o600."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike[str], mode: str = "wb") -> Iterator[IO]:
    """Open a temporary file beside ``path``; on success it replaces ``path`` atomically.

    On an exception the temporary file is removed and ``path`` is left as it was.
    """
    if mode not in ("w", "wb"):
        raise ValueError("atomic_open supports only 'w' and 'wb'")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode, encoding=None if "b" in mode else "utf-8") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, default_file_mode())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_open(path, "wb") as f:
        f.write(data)


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    with atomic_open(path, "w") as f:
        f.write(text)


def json_default(o: Any) -> Any:
    """``json.dumps(..., default=json_default)``: numpy scalars and arrays, and paths."""
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def json_finite(o: Any) -> Any:
    """``o`` with every NaN or infinite float (Python or numpy, at any depth) replaced by None,
    numpy scalars and arrays turned into Python numbers and lists, tuples into lists."""
    import numpy as np

    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: json_finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [json_finite(v) for v in o]
    if isinstance(o, np.ndarray):
        return json_finite(o.tolist())
    if isinstance(o, np.generic):
        return json_finite(o.item())
    return o


def json_dumps(obj: Any, indent: int | None = 2) -> str:
    """Strict JSON text of ``obj``: non-finite floats are written ``null`` (never ``NaN`` or
    ``Infinity``, which strict parsers reject); numpy values and paths as :func:`json_default`."""
    return json.dumps(json_finite(obj), indent=indent, default=json_default, allow_nan=False)


def read_json(path: str | os.PathLike[str], error: type[Exception], what: str = "file") -> Any:
    """The JSON document in ``path``; ``error`` (an :class:`~agilesight.errors.AgilesightError`) with one
    line naming the file (and the line of a syntax error) when it is missing, unreadable or not JSON."""
    p = Path(path)
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise error(f"{p}: {what} not found") from None
    except json.JSONDecodeError as e:
        raise error(f"{p}:{e.lineno}: corrupt JSON ({e.msg})") from None
    except (OSError, UnicodeDecodeError) as e:
        raise error(f"{p}: unreadable JSON ({type(e).__name__})") from None
