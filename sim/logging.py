"""Per-tick logging to a directory of ``.npz`` chunks, so an interrupted run keeps what it recorded.

>>> log = TickLogger("run_log", chunk_ticks=2000)
>>> log.record(t=0.0, q=q, v=v)          # any named arrays, same shapes every tick
>>> log.close()                           # (also on ``with`` exit); partial chunks are flushed
>>> data = read_log("run_log")            # dict name -> (ticks, ...) array

Each chunk ``chunk_000000.npz`` is written atomically (temp file + rename); :func:`read_log`
concatenates whatever complete chunks exist.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

__all__ = ["TickLogger", "read_log"]


class TickLogger:
    """Buffer named per-tick arrays and write every ``chunk_ticks`` ticks to ``path/chunk_XXXXXX.npz``.

    ``overwrite``: delete existing chunks in ``path`` (else append after them); ``compress``: zip the chunks
    (a CassieSim tick is ~100 floats, 1.6 MB per simulated second uncompressed)."""

    def __init__(self, path, chunk_ticks: int = 2000, overwrite: bool = True, compress: bool = False):
        if chunk_ticks < 1:
            raise ValueError(f"chunk_ticks must be >= 1, got {chunk_ticks}")
        self.path = Path(path)
        self.path.mkdir(parents=True, exist_ok=True)
        existing = sorted(self.path.glob("chunk_*.npz"))
        if existing and overwrite:
            for f in existing:
                f.unlink()
            existing = []
        self.chunk_ticks = int(chunk_ticks)
        self.compress = bool(compress)
        self._chunk = len(existing)
        self._buffer: dict[str, list[np.ndarray]] = {}
        self._count = 0
        self.ticks_written = 0
        self.closed = False

    def record(self, **fields) -> None:
        """Append one tick. Every call must give the same field names with the same shapes."""
        if self.closed:
            raise RuntimeError("TickLogger is closed")
        if self._buffer and set(fields) != set(self._buffer):
            raise ValueError(f"fields changed: had {sorted(self._buffer)}, got {sorted(fields)}")
        for name, value in fields.items():
            self._buffer.setdefault(name, []).append(np.array(value, dtype=float, copy=True))
        self._count += 1
        if self._count >= self.chunk_ticks:
            self.flush()

    def flush(self) -> None:
        """Write the buffered ticks (if any) as the next chunk."""
        if self._count == 0:
            return
        arrays = {name: np.stack(vals) for name, vals in self._buffer.items()}
        target = self.path / f"chunk_{self._chunk:06d}.npz"
        fd, tmp = tempfile.mkstemp(dir=self.path, prefix=".chunk.", suffix=".npz")
        with os.fdopen(fd, "wb") as fh:
            (np.savez_compressed if self.compress else np.savez)(fh, **arrays)
        os.replace(tmp, target)
        self._chunk += 1
        self.ticks_written += self._count
        self._buffer = {name: [] for name in self._buffer}
        self._count = 0

    def close(self) -> None:
        """Flush and refuse further records."""
        if not self.closed:
            self.flush()
            self.closed = True

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def __del__(self):  # best effort: keep what was recorded if the owner forgot to close
        try:
            self.close()
        except Exception:  # noqa: BLE001
            pass


def read_log(path, names=None) -> dict[str, np.ndarray]:
    """Concatenate every chunk in ``path`` into ``name -> (ticks, ...)`` arrays (empty dict if none); with
    ``names``, only those arrays are read (the others are not decompressed)."""
    files = sorted(Path(path).glob("chunk_*.npz"))
    parts: dict[str, list[np.ndarray]] = {}
    for f in files:
        with np.load(f) as data:
            for name in data.files if names is None else [n for n in names if n in data.files]:
                parts.setdefault(name, []).append(data[name])
    return {name: np.concatenate(vals) for name, vals in parts.items()}
