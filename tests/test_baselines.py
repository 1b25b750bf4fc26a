import json

import numpy as np

from app.cli import main
from conftest import tiny_bundle
from midget.bundle import save_bundle
from midget.data.synthetic import generate_corpus
from midget.metrics import baselines as B


def test_nearest_music_picks_the_closest_summary_after_z_scoring():
    pool = {"a": np.array([0.0, 0.0]), "b": np.array([10.0, 1.0]), "c": np.array([0.0, 2.0])}
    # the second dimension varies 10x less over the pool, so one unit of it weighs more
    assert B.nearest_music({"q": np.array([1.0, 1.9])}, pool) == {"q": "c"}
    assert B.nearest_music({"q": np.array([9.0, 0.9])}, pool) == {"q": "b"}


def test_fit_length_cuts_and_loops_with_a_continuous_root():
    t = np.arange(10, dtype=float)
    joints = np.zeros((10, 24, 3))
    joints[:, :, 0] = t[:, None]              # walks +1 m a frame along x
    assert np.array_equal(B.fit_length(joints, 4), joints[:4])
    looped = B.fit_length(joints, 25)
    assert looped.shape == (25, 24, 3)
    # the second copy starts where the first ended: root x is 0..9, 9..18, 18..24
    assert np.allclose(looped[:, 0, 0], np.r_[np.arange(10), np.arange(9, 19), np.arange(18, 23)])


def test_random_code_dances_have_the_asked_lengths():
    dances = B.random_code_dances(tiny_bundle(), {"x": 100, "y": 8})
    assert dances["x"].shape == (100, 24, 3) and dances["y"].shape == (8, 24, 3)
    assert np.isfinite(dances["x"]).all() and not np.allclose(dances["x"][0], dances["x"][50])


def test_eval_baselines_add_random_code_and_retrieval_rows(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("MIDGET_CACHE", str(tmp_path / "cache"))
    corpus = generate_corpus(tmp_path / "corpus", count=20, seconds=4.0, seed=1, progress=False)
    bundle = save_bundle(tiny_bundle(), tmp_path / "bundle")
    out = tmp_path / "result.json"
    assert main(["eval", "--generated", str(bundle), "--real", f"aistpp:{corpus}", "--split", "test",
                 "--baselines", "--json", str(out)]) == 0
    table = capsys.readouterr().out
    assert "Random codes" in table and "Retrieval (nearest music)" in table
    rows = json.loads(out.read_text())["rows"]
    assert rows["Random codes"]["n"] == rows["Retrieval (nearest music)"]["n"] == rows["Ground Truth"]["n"]


def test_retrieval_finds_the_training_dance_of_the_same_song(tmp_path):
    corpus = generate_corpus(tmp_path / "corpus", count=8, seconds=4.0, seed=2, progress=False)
    from midget.config import FeatureConfig
    from midget.data.aistpp import AISTDataset
    ds = AISTDataset(corpus)
    names = ds.names("all")
    train = {n: ds.load(n).joints for n in names}
    songs = {n: ds.music_path(n) for n in names}
    query = names[0]
    dances, chosen = B.retrieval_dances({query: songs[query]}, {query: 60}, train, songs,
                                        FeatureConfig(), tmp_path / "features")
    # the pool holds both dancers of the query's own song: the same music, distance 0
    assert songs[chosen[query]] == songs[query]
    assert dances[query].shape == (60, 24, 3)


def test_eval_baselines_need_a_bundle(tmp_path, capsys):
    corpus = generate_corpus(tmp_path / "corpus", count=4, seconds=4.0, seed=1, progress=False)
    motions = tmp_path / "m"
    motions.mkdir()
    np.savez(motions / "x.npz", joints=np.zeros((120, 24, 3)), fps=60)
    assert main(["eval", "--generated", str(motions), "--real", f"aistpp:{corpus}", "--baselines"]) == 2
    assert "needs a model bundle" in capsys.readouterr().err
