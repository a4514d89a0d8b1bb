"""One run cache and one append-only results store, used by ``casmm reproduce`` and every study.

Three things every long job needs, written once:

* :func:`digest` — a stable content key (sha256) of expressions, settings, arrays and files, so a
  cached result is reused only for the identical computation and a code change recomputes it;
* :class:`ArrayCache` — content-addressed ``.npz`` files (one run's arrays and a JSON
  provenance record), written atomically, so a killed job leaves no half file behind;
* :class:`RowStore` — an append-only JSON-lines file of finished rows keyed by their digest:
  a resumed job skips what is done, a line cut by a kill is ignored, and rows computed by other
  source (a ``stamp`` that differs) are discarded instead of mixed with new ones.

Plus :func:`atomic_write_text` / :func:`atomic_write_bytes` for the reports themselves.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path

import numpy as np

__all__ = ["digest", "source_digest", "atomic_write_text", "atomic_write_bytes", "ArrayCache", "RowStore"]


def _feed(h, part) -> None:
    if isinstance(part, bytes):
        h.update(part)
    elif isinstance(part, str):
        h.update(part.encode())
    elif isinstance(part, np.ndarray):
        h.update(np.ascontiguousarray(part, dtype=float).tobytes())
    else:
        h.update(json.dumps(part, sort_keys=True, default=float).encode())


def digest(*parts, length: int | None = None) -> str:
    """sha256 hex digest of ``parts`` in order (bytes, str, float arrays, or JSON-able values).

    Arrays are hashed as contiguous float64 bytes, other values as sorted-key JSON, so equal
    inputs give equal keys on every machine and in every process.
    """
    h = hashlib.sha256()
    for part in parts:
        _feed(h, part)
    out = h.hexdigest()
    return out[:length] if length else out


def source_digest(root, names, salt: str = "") -> str:
    """sha256 over the ``*.py`` files at ``names`` (files or folders) below ``root``.

    Content and relative path, not mtimes: a fresh clone keeps the digest.
    """
    root = Path(root)
    h = hashlib.sha256(salt.encode())
    for name in names:
        p = root / name
        for f in sorted(p.rglob("*.py")) if p.is_dir() else [p]:
            h.update(str(f.relative_to(root)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()


def atomic_write_bytes(path, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary sibling and ``os.replace``.

    A reader (or a rerun after a kill) sees the old file or the new one, never a part.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def atomic_write_text(path, text: str) -> Path:
    """:func:`atomic_write_bytes` for text (UTF-8)."""
    return atomic_write_bytes(path, text.encode())


class ArrayCache:
    """Content-addressed arrays on disk: ``folder/<key>.npz`` with a JSON ``meta`` record.

    Parameters
    ----------
    folder : str or Path
        Created on the first :meth:`put`.
    """

    def __init__(self, folder):
        self.folder = Path(folder)

    def path(self, key: str) -> Path:
        return self.folder / f"{key}.npz"

    def get(self, key: str):
        """``(arrays, meta)`` stored under ``key``, or None (also for a damaged file)."""
        path = self.path(key)
        if not path.exists():
            return None
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files if k != "__meta__"}
                meta = json.loads(str(z["__meta__"])) if "__meta__" in z.files else {}
        except (OSError, ValueError, KeyError, EOFError):
            return None  # cut by a kill before the rename (cannot happen) or damaged by hand
        return arrays, meta

    def put(self, key: str, arrays: dict, meta: dict | None = None) -> Path:
        """Store ``arrays`` (name -> array) and ``meta`` under ``key``, atomically."""
        self.folder.mkdir(parents=True, exist_ok=True)
        path = self.path(key)
        fd, tmp = tempfile.mkstemp(prefix=f".{key}.", suffix=".npz", dir=self.folder)
        try:
            with os.fdopen(fd, "wb") as fh:
                np.savez(fh, __meta__=json.dumps(meta or {}, default=str), **arrays)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return path


class RowStore:
    """Append-only JSON-lines store of finished rows, keyed by ``row["key"]``.

    Parameters
    ----------
    path : str or Path
        The ``.jsonl`` file (its folder is created).
    stamp : str, optional
        Digest of what the rows depend on (e.g. :func:`source_digest` of the study's sources).
        The first line of the file records it; rows written under another stamp are discarded
        when the store is opened, so a resume never mixes numbers from different code.
    fresh : bool
        Discard every stored row.

    Attributes
    ----------
    computed, reused : int
        Rows added in this process, and rows handed back by :meth:`get`.
    discarded : int
        Rows dropped when opening (stale stamp or ``fresh``).
    """

    def __init__(self, path, stamp: str | None = None, fresh: bool = False):
        self.path = Path(path)
        self.stamp = stamp
        self.rows: dict = {}
        self.computed = self.reused = self.discarded = 0
        self.path.parent.mkdir(parents=True, exist_ok=True)
        lines = self.path.read_text().splitlines() if self.path.exists() else []
        header = _parse(lines[0]) if lines else None
        has_header = isinstance(header, dict) and "__stamp__" in header
        old_stamp = header["__stamp__"] if has_header else None
        body = lines[1:] if has_header else lines
        if fresh or old_stamp != stamp:
            self.discarded = sum(1 for ln in body if ln.strip())
            self._rewrite()
        else:
            for line in body:
                row = _parse(line)
                if isinstance(row, dict) and "key" in row:
                    self.rows[row["key"]] = row

    def _rewrite(self) -> None:
        atomic_write_text(self.path, json.dumps({"__stamp__": self.stamp}) + "\n")

    def __contains__(self, key) -> bool:
        return key in self.rows

    def __len__(self) -> int:
        return len(self.rows)

    def get(self, key: str):
        """The stored row for ``key`` or None; counts a reuse."""
        row = self.rows.get(key)
        self.reused += row is not None
        return row

    def add(self, row: dict) -> dict:
        """Append ``row`` (must have a ``key``) and flush it to disk before returning."""
        if "key" not in row:
            raise ValueError("RowStore.add: a row needs a 'key'")
        self.computed += 1
        self.rows[row["key"]] = row
        with open(self.path, "a") as fh:
            fh.write(json.dumps(row, default=float) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
        return row

    def values(self) -> list:
        """Stored rows in the order they were first written."""
        return list(self.rows.values())


def _parse(line: str):
    try:
        return json.loads(line)
    except json.JSONDecodeError:
        return None  # a line cut by an interruption
