"""The cell cache: each cell's record on disk under the hash of its config.

``DIR/cells/<key>.json``, key = SHA-256 of the canonical JSON of the csfilter version and the
cell's full config. An entry is written to a temporary file and renamed into place, so a killed
process leaves either a whole entry or none, and two writers of the same cell write the same
bytes to the same name.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from .grid import Cell

__all__ = ["CellCache", "atomic_write"]


class CellCache:
    """Cell records on disk, ``root/cells/<key>.json``; each written atomically (temp + rename)."""

    def __init__(self, root: Path | str):
        self.root = Path(root)
        self.dir = self.root / "cells"

    def path(self, key: str) -> Path:
        return self.dir / f"{key}.json"

    def get(self, cell: Cell) -> dict[str, Any] | None:
        """The cached record of ``cell``, or None (absent, unreadable, or for another config)."""
        try:
            doc = json.loads(self.path(cell.key).read_text())
        except (OSError, ValueError):
            return None
        if not isinstance(doc, dict) or doc.get("key") != cell.key or doc.get("config") != cell.config.to_dict():
            return None
        return doc

    def put(self, record: Mapping[str, Any]) -> Path:
        key = str(record["key"])
        self.dir.mkdir(parents=True, exist_ok=True)
        text = json.dumps(record, allow_nan=False, separators=(",", ":"))
        fd, tmp = tempfile.mkstemp(prefix=f".{key[:16]}.", suffix=".tmp", dir=self.dir)
        try:
            with os.fdopen(fd, "w") as f:
                f.write(text)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.path(key))
        except BaseException:
            with _suppress():
                os.unlink(tmp)
            raise
        return self.path(key)

    def keys(self) -> list[str]:
        """Keys of every complete entry (temporary files are not entries)."""
        if not self.dir.is_dir():
            return []
        return sorted(p.stem for p in self.dir.glob("*.json"))


class _suppress:
    def __enter__(self) -> None:
        return None

    def __exit__(self, *exc: object) -> bool:
        return True


def atomic_write(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)
