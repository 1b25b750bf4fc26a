import json

import numpy as np

from app.cli import main
from conftest import tiny_bundle
from midget.bundle import save_bundle
from midget.data.synthetic import generate_corpus


def test_eval_generates_from_a_bundle_for_every_test_song(tmp_path, capsys):
    corpus = generate_corpus(tmp_path / "corpus", count=20, seconds=4.0, seed=1, progress=False)
    bundle = save_bundle(tiny_bundle(), tmp_path / "bundle")
    out = tmp_path / "result.json"
    assert main(["eval", "--generated", str(bundle), "--real", f"aistpp:{corpus}", "--split", "test",
                 "--json", str(out)]) == 0
    table = capsys.readouterr().out
    assert "Ground Truth" in table and "Generated" in table
    result = json.loads(out.read_text())
    gen = result["rows"]["Generated (bundle)"]
    assert gen["n"] == result["rows"]["Ground Truth"]["n"] >= 1
    assert 0 <= gen["ba"] <= 1 and np.isfinite(gen["div_k"])
    names = {r["name"] for r in result["per_sequence"] if r["row"] == "Generated (bundle)"}
    assert names == {r["name"] for r in result["per_sequence"] if r["row"] == "Ground Truth"}


def test_a_shipped_name_wins_over_a_directory_without_motions(tmp_path, capsys, monkeypatch):
    """`--generated default` in a directory that holds a run folder called default (no
    motion files in it) still means the shipped model."""
    corpus = generate_corpus(tmp_path / "corpus", count=20, seconds=4.0, seed=1, progress=False)
    (tmp_path / "default" / "vqvae").mkdir(parents=True)
    monkeypatch.chdir(tmp_path)
    assert main(["eval", "--generated", "default", "--real", f"aistpp:{corpus}", "--split", "test",
                 "--json", "r.json"]) == 0
    rows = json.loads((tmp_path / "r.json").read_text())["rows"]
    assert rows["Generated (default)"]["n"] == rows["Ground Truth"]["n"] >= 1
