"""The user's cache of derived artefacts (``WI2SAR_CACHE``, default ``~/.cache/wi2sar``; ``off`` disables): beam
tables (:mod:`wi2sar.sim.channel`), traced programs (:mod:`wi2sar.doa.programs`) and JAX's compiled executables
(:func:`wi2sar.mission.loop.enable_compile_cache`). Every entry is named by a hash of what it was derived from, so
a stale entry is never read; deleting the folder only costs the next startup. An entry that cannot be written, or
one that is damaged (then computed again), is logged as a warning (this module's logger)."""

from __future__ import annotations

import contextlib
import logging
import os
from pathlib import Path

_log = logging.getLogger(__name__)


def cache_dir(kind: str) -> Path | None:
    """The folder for ``kind`` entries (not created), or None when caching is off."""
    root = os.environ.get("WI2SAR_CACHE", str(Path.home() / ".cache" / "wi2sar"))
    if root.lower() == "off":
        return None
    return Path(root) / kind


def read_bytes(kind: str, key: str, suffix: str) -> bytes | None:
    """The cached entry ``key`` of ``kind``, or None (missing, unreadable, caching off)."""
    d = cache_dir(kind)
    if d is None:
        return None
    try:
        return (d / f"{key}{suffix}").read_bytes()
    except OSError:
        return None


def write_bytes(kind: str, key: str, suffix: str, data: bytes) -> None:
    """Keep ``data`` as entry ``key`` of ``kind``: written whole or not at all (a temporary file renamed: parallel
    workers may write the same entry); a read-only or full disk only loses the entry."""
    d = cache_dir(kind)
    if d is None:
        return
    path = d / f"{key}{suffix}"
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        d.mkdir(parents=True, exist_ok=True)
        tmp.write_bytes(data)
        os.replace(tmp, path)
    except OSError as exc:
        _log.warning("cache entry %s not kept (%s)", path, exc)
        with contextlib.suppress(OSError):  # the partial file, if one was written
            tmp.unlink(missing_ok=True)


def content_key(tag: bytes, *arrays) -> str:
    """A key for entries derived from ``arrays`` (their shapes, dtypes and bytes) under ``tag``."""
    import hashlib

    import numpy as np

    h = hashlib.sha256(tag)
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(f"{a.shape}{a.dtype.str}".encode() + a.tobytes())
    return h.hexdigest()[:32]


def cached_arrays(kind: str, key: str, compute) -> tuple:
    """``compute()`` (a tuple of NumPy arrays) once per key, kept as .npz; read back as the same arrays."""
    import io

    import numpy as np

    data = read_bytes(kind, key, ".npz")
    if data is not None:
        try:
            with np.load(io.BytesIO(data)) as z:
                return tuple(z[f"a{i}"] for i in range(len(z.files)))
        except (OSError, ValueError, KeyError) as exc:
            _log.warning("cache entry %s/%s.npz is damaged (%s); computing it again", kind, key, exc)
    arrays = tuple(compute())
    if cache_dir(kind) is not None:
        buf = io.BytesIO()
        np.savez(buf, **{f"a{i}": a for i, a in enumerate(arrays)})
        write_bytes(kind, key, ".npz", buf.getvalue())
    return arrays


__all__ = ["cache_dir", "read_bytes", "write_bytes", "content_key", "cached_arrays"]
