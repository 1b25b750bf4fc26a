"""The shipped default model (midget/weights/default): found by name, checksum verified, small."""

import numpy as np

from midget.bundle import WEIGHTS_DIR, available, load_bundle
from midget.options import GenerationOptions


def test_default_model_is_shipped_verified_and_under_25_mb():
    assert "default" in available()
    files = list((WEIGHTS_DIR / "default").iterdir())
    assert sum(f.stat().st_size for f in files) <= 25 * 1024 * 1024
    b = load_bundle("default")  # verifies the sha256 of the weights
    assert b.cfg.preset == "small" and b.cfg.gpt.lookahead_codes == 0
    assert b.info["seed"] == 0 and b.info["steps"] == b.cfg.gpt_train.steps


def test_default_model_dances_to_a_synthetic_song():
    from midget.data.synthetic import render_song
    from midget.generate import generate

    audio, sr = render_song("house", 8.0, seed=3)
    m = generate(load_bundle("default"), audio, sr, options=GenerationOptions(seed=0))
    assert m.joints.shape == (480, 24, 3) and np.isfinite(m.joints).all()
    speed = np.linalg.norm(np.diff(m.joints, axis=0), axis=-1).mean() * 60  # m/s, mean over joints
    assert 0.02 < speed < 3.0                       # it moves, and like a body, not noise
    assert m.joints[..., 1].min() > -0.2            # stays on (about) the floor
