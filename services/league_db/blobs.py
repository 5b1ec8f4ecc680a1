"""Content-addressed checkpoint blobs: `<root>/<sha[:2]>/<sha>`, written atomically, verified on read."""

from __future__ import annotations

import hashlib
import os
import pathlib

from services.common.files import write_atomic


class BlobError(RuntimeError):
    """A blob that is missing or whose bytes no longer hash to its name."""


class BlobStore:
    def __init__(self, root: str | os.PathLike, create: bool = True):
        self.root = pathlib.Path(root)
        if create:
            self.root.mkdir(parents=True, exist_ok=True)

    def path(self, sha256: str) -> pathlib.Path:
        if len(sha256) != 64 or any(c not in "0123456789abcdef" for c in sha256):
            raise BlobError(f"not a sha256 hex digest: {sha256!r}")
        return self.root / sha256[:2] / sha256

    def put(self, data: bytes) -> str:
        """Stores the bytes durably (temp file, fsync, rename, fsync dir); returns their sha256."""
        sha = hashlib.sha256(data).hexdigest()
        path = self.path(sha)
        if path.is_file() and self._verified(path, sha):
            return sha
        write_atomic(path, data)
        return sha

    @staticmethod
    def _verified(path: pathlib.Path, sha: str) -> bool:
        return hashlib.sha256(path.read_bytes()).hexdigest() == sha

    def get(self, sha256: str) -> bytes:
        path = self.path(sha256)
        if not path.is_file():
            raise BlobError(f"blob {sha256[:16]}... is missing")
        data = path.read_bytes()
        if hashlib.sha256(data).hexdigest() != sha256:
            raise BlobError(f"blob {sha256[:16]}... is corrupted (its bytes no longer match its hash)")
        return data

    def size(self, sha256: str) -> int:
        return self.path(sha256).stat().st_size
