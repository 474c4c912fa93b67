"""Immutable artifacts on disk: written atomically (temp file, fsync, rename), checksummed.

Layout: ``<data_dir>/artifacts/<session id>/<name>``; uploads stream into ``<data_dir>/tmp``
first, so an interrupted upload leaves nothing in the artifact tree.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
from pathlib import Path

__all__ = ["ArtifactStore", "StoredFile", "fsync_dir", "sha256_file"]

_CHUNK = 1 << 20


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        while chunk := f.read(_CHUNK):
            h.update(chunk)
    return h.hexdigest()


def fsync_dir(path: Path) -> None:
    """Make a rename inside ``path`` durable."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class StoredFile:
    """Where an artifact landed, relative to the store, with its checksum and size."""

    def __init__(self, relpath: str, sha256: str, size_bytes: int) -> None:
        self.relpath, self.sha256, self.size_bytes = relpath, sha256, size_bytes


class ArtifactStore:
    def __init__(self, root: Path, tmp_dir: Path) -> None:
        self.root = root
        self.tmp_dir = tmp_dir
        root.mkdir(parents=True, exist_ok=True)
        tmp_dir.mkdir(parents=True, exist_ok=True)

    def temp_file(self, suffix: str = "") -> Path:
        """A fresh file in the data directory's temp area (same filesystem: rename works)."""
        fd, name = tempfile.mkstemp(dir=self.tmp_dir, suffix=suffix)
        os.close(fd)
        return Path(name)

    def put_bytes(self, session_id: str, name: str, data: bytes) -> StoredFile:
        tmp = self.temp_file()
        with tmp.open("wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        return self.put_file(session_id, name, tmp)

    def put_file(self, session_id: str, name: str, src: Path) -> StoredFile:
        """Move ``src`` (a temp file of this store) into place atomically."""
        folder = self.root / session_id
        folder.mkdir(parents=True, exist_ok=True)
        with src.open("rb") as f:
            os.fsync(f.fileno())
        digest = sha256_file(src)
        size = src.stat().st_size
        dest = folder / name
        os.replace(src, dest)
        fsync_dir(folder)
        return StoredFile(f"{session_id}/{name}", digest, size)

    def path(self, relpath: str) -> Path:
        p = (self.root / relpath).resolve()
        if self.root.resolve() not in p.parents:
            raise ValueError(f"artifact path escapes the store: {relpath}")
        return p

    def verify(self, relpath: str, sha256: str) -> bool:
        return sha256_file(self.path(relpath)) == sha256

    def delete_session(self, session_id: str) -> None:
        shutil.rmtree(self.root / session_id, ignore_errors=True)

    def sweep_tmp(self) -> int:
        """Remove leftovers of uploads interrupted by a crash; returns how many."""
        n = 0
        for p in self.tmp_dir.iterdir():
            p.unlink(missing_ok=True)
            n += 1
        return n
