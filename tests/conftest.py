import pathlib

import dataclasses

import pytest
import torch

ROOT = pathlib.Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data"


@pytest.fixture
def data_dir() -> pathlib.Path:
    return DATA


def tiny_bundle(lookahead: int = 0, seed: int = 0):
    """A complete `tiny` model with random weights: enough for every property of the
    generation path that holds for any weights (streaming = offline, timing, I/O)."""
    from midget.audio.features import feature_dim
    from midget.bundle import Bundle, build_models
    from midget.config import preset

    cfg = preset("tiny")
    d = feature_dim(cfg.features)
    cfg = dataclasses.replace(cfg, music=dataclasses.replace(cfg.music, in_dim=d),
                              gpt=dataclasses.replace(cfg.gpt, lookahead_codes=lookahead))
    torch.manual_seed(seed)
    vq, music, gpt = build_models(cfg)
    with torch.no_grad():  # one training-mode pass seeds the codebooks from encoder outputs
        vq.train()(torch.randn(8, 64, 72))
    stats = {"feat_mean": torch.zeros(d), "feat_std": torch.ones(d) * 3}
    return Bundle(cfg, vq, music, gpt, stats).eval()
