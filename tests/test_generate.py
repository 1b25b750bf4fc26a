"""DanceSession and bundles on randomly initialised tiny models (the properties hold for
any weights): streaming equals offline, chunk timing, dancers, bundle round trip and refusals."""
import pickle

import numpy as np
import pytest
import torch

from midget.audio.signals import click_track
from midget.bundle import load_bundle, save_bundle
from midget.errors import MidgetError
from midget.generate import DanceSession, chunks_to_motion, generate
from midget.options import GenerationOptions
from conftest import tiny_bundle


@pytest.fixture(scope="module")
def bundle():
    return tiny_bundle()


@pytest.fixture(scope="module")
def song():
    audio, _ = click_track(120, 4.0, 44100)
    return audio, 44100


def stream(bundle, audio, sr, blocks, options=None):
    s = DanceSession(bundle, options)
    chunks, i = [], 0
    for n in blocks:
        chunks += s.push(audio[i:i + n], sr)
        i += n
    chunks += s.push(audio[i:], sr)
    chunks += s.flush()
    return chunks


@pytest.mark.slow
def test_compiled_session_dances_the_eager_dance(song):
    """Bundle.compile_step: the GPT and extractor steps are one graph each over a whole song
    (filling ring, full ring), the decoder two (the first chunk alone, then the beat-guided
    draws, 4 a dancer); the same codes and joints as eager."""
    audio, sr = song
    eager = generate(tiny_bundle(), audio, options=GenerationOptions(seed=2, dancers=2), sr=sr)
    torch._dynamo.reset()
    torch._dynamo.utils.counters.clear()
    compiled = generate(tiny_bundle().compile_step(), audio, options=GenerationOptions(seed=2, dancers=2), sr=sr)
    assert torch._dynamo.utils.counters["stats"]["unique_graphs"] == 4
    np.testing.assert_array_equal(compiled.codes_up, eager.codes_up)
    np.testing.assert_array_equal(compiled.codes_down, eager.codes_down)
    np.testing.assert_allclose(compiled.joints, eager.joints, atol=1e-4)


@pytest.mark.parametrize("guide", [0, 8])
def test_streaming_in_random_blocks_equals_offline_bit_for_bit(bundle, song, guide):
    audio, sr = song
    offline = generate(bundle, audio, sr, options=GenerationOptions(seed=3, temperature=1.0, beat_guide=guide))
    rng = np.random.default_rng(0)
    blocks = rng.integers(1, 9000, size=60)
    chunks = stream(bundle, audio, sr, blocks, GenerationOptions(seed=3, beat_guide=guide))
    m = chunks_to_motion(chunks, frames=offline.frames)
    np.testing.assert_array_equal(m.joints, offline.joints)
    np.testing.assert_array_equal(m.codes_up, offline.codes_up)
    assert offline.joints.shape == (240, 24, 3) and np.isfinite(offline.joints).all()


def test_chunk_clock(bundle, song):
    audio, sr = song
    chunks = stream(bundle, audio, sr, [sr])
    assert [c.index for c in chunks] == list(range(len(chunks)))
    assert all(c.joints.shape == (1, 8, 24, 3) for c in chunks)
    # lookahead 0: chunk t exists once chunk t-1's audio (8t frames) has arrived
    s = DanceSession(bundle)
    hop = sr * 512 // 30720
    got = s.push(audio[: 9 * hop + hop // 2], sr)           # 8 frames out of the resampler
    assert [c.index for c in got] == [0, 1]


def test_lookahead_one_waits_for_its_own_chunk(song):
    audio, sr = song
    b = tiny_bundle(lookahead=1)
    s = DanceSession(b)
    hop = sr * 512 // 30720
    got = s.push(audio[: 9 * hop + hop // 2], sr)
    assert [c.index for c in got] == [0]                     # chunk 1 needs frames 8..15
    got = s.push(audio[9 * hop + hop // 2: 17 * hop + hop // 2], sr)
    assert [c.index for c in got] == [1]
    with pytest.raises(MidgetError, match="trained with lookahead_codes=1"):
        DanceSession(b, lookahead=0)


def test_seeds_and_dancers(bundle, song):
    audio, sr = song
    a = generate(bundle, audio, sr, options=GenerationOptions(seed=1))
    b = generate(bundle, audio, sr, options=GenerationOptions(seed=2))
    assert not np.array_equal(a.codes_up, b.codes_up)
    two = generate(bundle, audio, sr, options=GenerationOptions(seed=1, dancers=2))
    assert two.joints.shape == (2, 240, 24, 3)
    greedy = generate(bundle, audio, sr, options=GenerationOptions(temperature=0.0, dancers=2))
    np.testing.assert_array_equal(greedy.codes_up[0], greedy.codes_up[1])


def test_catch_up_skips_to_the_newest_chunk(bundle, song):
    audio, sr = song
    s = DanceSession(bundle)
    got = s.push(audio[: sr], sr, catch_up=True)             # one block, ~7 chunks of audio
    assert [c.index for c in got][0] == 0 and len(got) == 2
    assert s.dropped >= 5 and got[-1].index == s.next_chunk - 1


def test_bundle_round_trip(tmp_path, bundle, song):
    audio, sr = song
    save_bundle(bundle, tmp_path / "b")
    loaded = load_bundle(tmp_path / "b")
    assert loaded.cfg == bundle.cfg
    np.testing.assert_array_equal(generate(loaded, audio, sr).joints, generate(bundle, audio, sr).joints)


def test_bundle_refusals(tmp_path, bundle):
    d = save_bundle(bundle, tmp_path / "b")
    w = d / "model.safetensors"
    good = w.read_bytes()
    w.write_bytes(good[: len(good) // 2])
    with pytest.raises(MidgetError, match="model.safetensors: (not a safetensors|checksum mismatch)"):
        load_bundle(d)
    w.write_bytes(pickle.dumps({"w": np.zeros(3)}))
    with pytest.raises(MidgetError, match="is a pickle/zip archive, not safetensors; refusing"):
        load_bundle(d)
    w.write_bytes(good[:-1] + bytes([good[-1] ^ 1]))
    with pytest.raises(MidgetError, match="checksum mismatch"):
        load_bundle(d)
    with pytest.raises(MidgetError, match="no bundle named or at 'nonesuch'; available:"):
        load_bundle("nonesuch")


def test_bundle_with_config_of_another_preset_names_the_tensor(tmp_path, bundle):
    import json
    d = save_bundle(bundle, tmp_path / "b")
    meta = json.loads((d / "bundle.json").read_text())
    meta["config"]["gpt"]["n_embd"] = 64
    (d / "bundle.json").write_text(json.dumps(meta))
    with pytest.raises(MidgetError, match="gpt: tensor '.*' has shape"):
        load_bundle(d)
    meta["config"]["gpt"]["n_heads"] = 4
    (d / "bundle.json").write_text(json.dumps(meta))
    with pytest.raises(MidgetError, match="unknown field 'n_heads' for GPTConfig"):
        load_bundle(d)


def test_a_bundle_can_say_how_it_dances_by_default(tmp_path):
    """info["beat_guide"] (midget.bundle.update_info) is the guidance a session uses unless
    given one; the weights' checksum still holds after the edit."""
    from midget.bundle import update_info
    from midget.options import BEAT_GUIDE

    d = save_bundle(tiny_bundle(), tmp_path / "b")
    assert DanceSession(load_bundle(d)).beat_guide == BEAT_GUIDE
    assert update_info(d, beat_guide=0)["beat_guide"] == 0
    b = load_bundle(d)                                   # verifies the sha256 again
    assert DanceSession(b).beat_guide == 0 and DanceSession(b, GenerationOptions(beat_guide=3)).beat_guide == 3
    with pytest.raises(MidgetError, match="cannot read the bundle's config"):
        update_info(tmp_path / "nothing", beat_guide=0)
