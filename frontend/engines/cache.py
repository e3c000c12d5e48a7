"""The conversion cache: one folder per converted network, keyed by what determines its contents.

An entry is ``<root>/<key>/`` holding the converted files and ``entry.json`` (its key's parts,
written last). It is built in a temporary folder ``<root>/.tmp-<random>/`` and renamed into place
in one step, so a reader never sees a half-written entry: a run killed mid-write leaves only a
``.tmp-*`` folder (removed by later runs once it is an hour old), and two runs converting the same
network at once both finish, the first rename winning and the other's copy being discarded. A
folder at an entry's name without ``entry.json`` (copied by hand, truncated disk) is ignored and
replaced.

The key hashes the network's weights (their bytes, not the file's name or date), its
architecture, the input size, the batch dimension as converted, the precision and the engine's
version (see :func:`weights_digest`, :meth:`ModelCache.key`).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from torch import nn

from frontend.errors import FrontendError

#: Environment variable overriding the cache folder (the ``runtime.cache_dir`` setting wins).
CACHE_ENV = "SCSLAM_CACHE_DIR"
#: The file that marks an entry as complete (written last, inside the temporary folder).
MANIFEST = "entry.json"
#: Temporary folders older than this (seconds) belong to a run that died; they are removed.
STALE_SECONDS = 3600.0


def default_cache_dir() -> Path:
    """``$SCSLAM_CACHE_DIR``, else ``$XDG_CACHE_HOME/scslam``, else ``~/.cache/scslam``."""
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base).expanduser() / "scslam"


def weights_digest(model: nn.Module) -> str:
    """A hash of every parameter and buffer of ``model`` (names, shapes, dtypes and bytes) and of
    its architecture (``arch_config()`` where it has one, else its class name)."""
    h = hashlib.blake2b(digest_size=16)
    arch = model.arch_config() if hasattr(model, "arch_config") else {"class": type(model).__name__}
    h.update(json.dumps(arch, sort_keys=True, default=str).encode())
    for name, t in sorted(model.state_dict().items()):
        t = t.detach().cpu().contiguous()
        h.update(f"{name}:{tuple(t.shape)}:{t.dtype}".encode())
        if t.numel():  # the tensor's own bytes, not a copy of them
            h.update(memoryview(t.reshape(-1).view(torch.uint8).numpy() if t.dtype != torch.bool else t.reshape(-1).numpy()))
    return h.hexdigest()


class ModelCache:
    """Converted networks under ``root`` (created when first written)."""

    def __init__(self, root: str | os.PathLike | None = None):
        self.root = Path(root).expanduser() if root else default_cache_dir()

    @staticmethod
    def key(**parts: Any) -> str:
        """The entry name of ``parts`` (a stable hash of their JSON)."""
        text = json.dumps(parts, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:32]

    def lookup(self, key: str) -> Path | None:
        """The complete entry ``key``, or None (missing or without its manifest)."""
        entry = self.root / key
        return entry if (entry / MANIFEST).is_file() else None

    def get_or_create(self, key: str, parts: dict, build: Callable[[Path], Any]) -> tuple[Path, bool]:
        """The entry ``key``; when missing, ``build(folder)`` writes its files into an empty
        temporary folder, which becomes the entry atomically.

        Returns:
            ``(entry folder, True when this call built it)``.

        Raises:
            FrontendError: the cache folder cannot be written.
        """
        found = self.lookup(key)
        if found is not None:
            return found, False
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            self._remove_stale()
            tmp = self.root / f".tmp-{uuid.uuid4().hex}"
            tmp.mkdir()
        except OSError as exc:
            raise FrontendError(f"runtime.cache_dir: cannot write the conversion cache {self.root} ({exc.strerror or exc})") from None
        try:
            build(tmp)
            (tmp / MANIFEST).write_text(json.dumps(parts, sort_keys=True, default=str, indent=1))
            entry = self.root / key
            if entry.exists() and self.lookup(key) is None:  # an incomplete folder at the name: set it aside
                with contextlib.suppress(OSError):
                    os.rename(entry, self.root / f".tmp-{uuid.uuid4().hex}")
            try:
                os.rename(tmp, entry)
            except OSError:
                if self.lookup(key) is None:  # not a concurrent winner: a real failure
                    raise
            return entry, True
        finally:
            if tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)

    def _remove_stale(self) -> None:
        now = time.time()
        for path in self.root.glob(".tmp-*"):
            with contextlib.suppress(OSError):
                if now - path.stat().st_mtime > STALE_SECONDS:
                    shutil.rmtree(path, ignore_errors=True)
