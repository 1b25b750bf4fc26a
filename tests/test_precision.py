"""GPT precision: fp32 is the reference bit for bit; bf16 runs and its agreement is measured."""

import numpy as np
import pytest
import torch

from midget.data.synthetic import render_song
from midget.errors import MidgetError
from midget.generate import generate
from midget.precision import code_agreement
from tests.conftest import tiny_bundle


@pytest.fixture(scope="module")
def song():
    audio, sr = render_song("house", 6.0, seed=0)
    return audio, sr


def test_same_precision_agrees_everywhere(song):
    audio, sr = song
    r = code_agreement(tiny_bundle(), tiny_bundle(), audio, sr)
    assert r["steps"] >= 40                      # 6 s = 45 chunks, one seed
    assert r["agree_up"] == r["agree_down"] == 1.0
    assert r["free_identical"] and r["free_first_difference"] is None


def test_bf16_runs_and_reports_its_agreement(song):
    audio, sr = song
    ref, low = tiny_bundle(), tiny_bundle().set_precision("bf16")
    assert low.precision == "bf16" and next(low.gpt.parameters()).dtype == torch.bfloat16
    assert low.music.parameters().__next__().dtype == torch.float32   # only the GPT changes
    r = code_agreement(ref, low, audio, sr)
    assert 0.0 <= r["agree_up"] <= 1.0 and 0.0 <= r["agree_down"] <= 1.0
    # random weights give near-flat logits, the hardest case; most decisions still hold
    assert r["agree_up"] > 0.5 and r["agree_down"] > 0.5
    m = generate(low, audio, sr, temperature=0.0)
    assert np.isfinite(m.joints).all() and m.joints.dtype == np.float32


def test_bad_precision_is_refused():
    with pytest.raises(MidgetError, match="expected fp32, bf16, fp16"):
        tiny_bundle().set_precision("int4")
    if not torch.cuda.is_available():
        with pytest.raises(MidgetError, match="fp16 needs a CUDA device"):
            tiny_bundle().set_precision("fp16")
