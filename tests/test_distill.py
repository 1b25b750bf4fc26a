"""`midget data distill` (a model's own beat-guided dances as a corpus) and `train gpt --init`
(fine-tuning from a bundle): the corpus holds exactly what guided generation dances, and a
fine-tune starts from exactly the bundle it names."""

import numpy as np
import pytest
import torch

from midget.distill import guided_name
from midget.errors import MidgetError
from midget.options import GenerationOptions


def test_guided_names_keep_the_song_and_mark_the_dancer():
    from midget.data.aistpp import music_id, parse_name

    g = guided_name("gHS_sBM_cAll_d08_mHS0000_ch01")
    assert g == "gHS_sBM_cAll_d908_mHS0000_ch01"
    assert music_id(g) == "mHS0000" and parse_name(g)["genre"] == "HS"


@pytest.mark.slow
def test_distilled_corpus_is_the_guided_dances_and_init_starts_from_the_bundle(tmp_path):
    from safetensors.torch import load_file

    from midget.bundle import load_bundle, read_info, update_info
    from midget.data.aistpp import AISTDataset
    from midget.distill import distill_corpus
    from midget.generate import generate
    from midget.train.gpt import train_gpt
    from midget.train.loop import resolve_data
    from midget.train.vqvae import train_vqvae

    cache = tmp_path / "cache"
    train_vqvae("tiny", "synthetic:12x8", tmp_path / "vq", steps=4, cache_dir=cache, progress=False,
                pose="rotations")   # a posed skeleton: its rotations are written as they are
    r = train_gpt(tmp_path / "vq", "synthetic:12x8", tmp_path / "gpt", steps=4, cache_dir=cache, progress=False)
    bundle = load_bundle(r["bundle"])
    source = AISTDataset(resolve_data("synthetic:12x8", "tiny", cache))

    out = tmp_path / "distill"
    m = distill_corpus(bundle, source.root, out, draws=2, progress=False)
    ds = AISTDataset(out)
    train = source.names("train")
    assert ds.names("train") == [guided_name(n) for n in train] + train
    assert ds.names("val") == source.names("val") and ds.names("test") == source.names("test")
    assert m["guided"] == [guided_name(n) for n in train] and m["draws"] == 2
    for k in (0, len(train) - 1):   # the k-th train song danced with seed k, written losslessly
        song = source.music_path(train[k])
        want = generate(bundle, song, options=GenerationOptions(seed=k, beat_guide=2, foot_lock=False, smooth=0.0)).joints
        got = ds.load(guided_name(train[k]), require_music=True)
        assert got.music_path.samefile(song)
        np.testing.assert_allclose(got.joints, want, atol=1e-4)   # metres: axis-angle round trip
    np.testing.assert_array_equal(ds.load(train[0]).joints, source.load(train[0]).joints)

    first = out / "motions" / f"{guided_name(train[0])}.pkl"   # a rerun continues: only the missing one
    last = out / "motions" / f"{guided_name(train[-1])}.pkl"
    first.unlink()
    before = last.stat().st_mtime_ns
    distill_corpus(bundle, source.root, out, draws=2, progress=False)
    assert first.is_file() and last.stat().st_mtime_ns == before

    # --init with no steps: the bundle it writes is the one it started from, guided as it was
    update_info(r["bundle"], guide_jerk=1.5)
    r0 = train_gpt(tmp_path / "vq", str(out), tmp_path / "ft", steps=0, cache_dir=cache, progress=False,
                   init=r["bundle"])
    a, b = load_file(f"{r['bundle']}/model.safetensors"), load_file(f"{r0['bundle']}/model.safetensors")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert read_info(r0["bundle"])["guide_jerk"] == 1.5
    # a fine-tune resumes like any run: one step, then a second, equals two straight
    train_gpt(tmp_path / "vq", str(out), tmp_path / "ft1", steps=2, cache_dir=cache, progress=False,
              init=r["bundle"])
    train_gpt(tmp_path / "vq", str(out), tmp_path / "ft2r", steps=1, cache_dir=cache, progress=False,
              init=r["bundle"])
    train_gpt(tmp_path / "vq", str(out), tmp_path / "ft2r", steps=2, cache_dir=cache, progress=False,
              init=r["bundle"], resume=True)
    a, b = load_file(f"{tmp_path}/ft1/bundle/model.safetensors"), load_file(f"{tmp_path}/ft2r/bundle/model.safetensors")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    with pytest.raises(MidgetError, match="gpt.beat_dim"):
        train_gpt(tmp_path / "vq", str(out), tmp_path / "ft_beat", steps=1, cache_dir=cache, progress=False,
                  init=r["bundle"], beat_input=True)
    train_vqvae("tiny", "synthetic:12x8", tmp_path / "vq2", steps=4, cache_dir=cache, progress=False, seed=1,
                pose="rotations")
    with pytest.raises(MidgetError, match="its VQ-VAE is not the --vqvae run's"):
        train_gpt(tmp_path / "vq2", str(out), tmp_path / "ft3", steps=1, cache_dir=cache, progress=False,
                  init=r["bundle"])
    with pytest.raises(MidgetError, match="at least 2 draws"):
        distill_corpus(bundle, source.root, tmp_path / "d2", draws=1, progress=False)
