"""Where a corpus came from: what a bundle records about the data it was trained on.

Importers and the synthetic generator write CORPUS/manifest.json; the ones that read data
made by others (Dance with Melody, CMU BVH) put a ``source`` line and a ``licence`` line
in it (the licence line carries the citation the authors ask for). A mixed corpus
(midget/data/mix.py) names its sources and their weights in mix.json. `provenance` turns
either into a list of plain dicts, one per source, that `train gpt` stores in the bundle's
info (``info["sources"]``), so a shipped model says what it learned from and whom to cite.
"""

from __future__ import annotations

import json
from pathlib import Path

from midget.data.mix import MIX_FILE

_FIELDS = ("generator", "source", "licence")


def _manifest(root: Path) -> dict:
    try:
        data = json.loads((root / "manifest.json").read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def _one(root: Path, weight: float | None = None) -> dict:
    m = _manifest(root)
    entry = {"name": root.name}
    entry.update({k: m[k] for k in _FIELDS if isinstance(m.get(k), str)})
    if isinstance(m.get("minutes"), dict):
        entry["minutes"] = {k: round(float(v), 1) for k, v in m["minutes"].items()}
    if weight is not None:
        entry["weight"] = round(float(weight), 4)
    return entry


def provenance(root) -> list[dict]:
    """One dict per source of the corpus at `root`: its directory name, and where its
    manifest says so, the generator, the source line, the licence (citation) line and the
    minutes per style; a mix's entries also carry their sampling weight."""
    root = Path(root)
    try:
        mix = json.loads((root / MIX_FILE).read_text())
    except (OSError, ValueError):
        return [_one(root)]
    return [_one(Path(s["path"]), s.get("weight")) for s in mix.get("sources", [])]
