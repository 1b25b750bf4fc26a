"""The SHA-256 of a file, read in 1 MiB pieces: what shipped weights are verified against
(bundles, midget/bundle.py; the learned beat clock, midget/audio/beatlearn.py)."""

from __future__ import annotations

import hashlib
from pathlib import Path


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
