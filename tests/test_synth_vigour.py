"""The synthetic dancer with a person's energy (`generate_corpus(vigour=...)`, `data synth --vigour`):
opt-in, so the default corpus is the same bytes as before it existed."""

import hashlib
from pathlib import Path

import numpy as np
import pytest

from midget.data.aistpp import AISTDataset
from midget.data.synthetic import generate_corpus
from midget.errors import MidgetError
from midget.metrics.energy import energy_scores

# sha256 over (relative path, bytes) of every file of generate_corpus(count=14, seconds=8, seed=0),
# written by the code before vigour existed
DEFAULT_DIGEST = "f2b986e2e870cc5d7a5c6d772ba1cbf701df4424f41dfffafa04d0f0b7351213"


def digest(root: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(q for q in root.rglob("*") if q.is_file()):
        h.update(p.relative_to(root).as_posix().encode())
        h.update(p.read_bytes())
    return h.hexdigest()


def test_the_default_corpus_is_the_same_bytes(tmp_path):
    assert digest(generate_corpus(tmp_path / "c", 14, 8.0, seed=0, progress=False)) == DEFAULT_DIGEST
    assert digest(generate_corpus(tmp_path / "v", 14, 8.0, seed=0, progress=False, vigour=1.0)) == DEFAULT_DIGEST


def test_vigour_dances_the_same_songs_bigger(tmp_path):
    plain = generate_corpus(tmp_path / "plain", 4, 8.0, seed=2, progress=False)
    big = generate_corpus(tmp_path / "big", 4, 8.0, seed=2, progress=False, vigour=1.5)
    for w in sorted((plain / "wavs").glob("*.wav")):
        assert (big / "wavs" / w.name).read_bytes() == w.read_bytes()          # the same music
    a, b = AISTDataset(plain), AISTDataset(big)
    ratios = []
    for name in a.names("all"):
        ja, jb = a.load(name).joints, b.load(name).joints
        ratios.append(energy_scores(jb)["joint_speed"] / energy_scores(ja)["joint_speed"])
        bones = np.linalg.norm(jb[:, 1:4] - jb[:, :1], axis=-1)
        assert np.ptp(bones, axis=0).max() < 1e-5                                # still SMPL's bones
    assert min(ratios) > 1.1 and np.mean(ratios) > 1.25


@pytest.mark.parametrize("v", [0.5, 2.5])
def test_vigour_out_of_range_is_refused(tmp_path, v):
    with pytest.raises(MidgetError, match="--vigour"):
        generate_corpus(tmp_path / "c", 2, 4.0, seed=0, progress=False, vigour=v)
