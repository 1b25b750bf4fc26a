import json

import numpy as np

from app.cli import main
from conftest import tiny_bundle
from midget.bundle import save_bundle
from midget.options import BEAT_GUIDE
from midget.data.synthetic import generate_corpus


def test_eval_generates_from_a_bundle_for_every_test_song(tmp_path, capsys):
    corpus = generate_corpus(tmp_path / "corpus", count=20, seconds=4.0, seed=1, progress=False)
    bundle = save_bundle(tiny_bundle(), tmp_path / "bundle")
    out = tmp_path / "result.json"
    assert main(["eval", "--generated", str(bundle), "--real", f"aistpp:{corpus}", "--split", "test",
                 "--json", str(out), "--shifts", "6", "--baselines"]) == 0
    table = capsys.readouterr().out
    assert "Ground Truth" in table and "Generated" in table and f"beat guide {BEAT_GUIDE}" in table
    # the shift table: 13 shifts -6..6; the real dances peak at 0 (their stops are on the beat)
    head, = [ln for ln in table.splitlines() if ln.startswith("s ")]
    assert head.split()[1:] == [f"{s:+d}" for s in range(-6, 7)]
    gt, = [ln for ln in table.splitlines() if ln.startswith("Ground Truth ") and len(ln.split()) == 15]
    vals = [float(v) for v in gt.split()[2:]]
    assert vals.index(max(vals)) in (5, 6, 7)          # within a frame of no shift
    shifts = table.split(head)[1].splitlines()
    for row in ("Generated (bundle)", "Random codes", "Retrieval (nearest music)"):  # every row once
        assert sum(ln.startswith(row + " ") and len(ln.split()) == len(row.split()) + 13 for ln in shifts) == 1, row
    result = json.loads(out.read_text())
    gen = result["rows"]["Generated (bundle)"]
    assert gen["n"] == result["rows"]["Ground Truth"]["n"] >= 1
    # the physical table holds the same rows; the corpus's skeleton is rigid, on the floor, planted
    phys = table.split("Method")[2].split(head)[0].splitlines()
    assert phys[0].split()[:3] == ["PFC", "PFC_all", "CV_med%"]
    for row in ("Ground Truth", "Generated (bundle)", "Random codes", "Retrieval (nearest music)"):
        assert sum(ln.startswith(row + " ") for ln in phys) == 1, row
        assert result["rows"][row]["jitter"] > 0 and result["rows"][row]["pfc"] >= 0, row
    truth = result["rows"]["Ground Truth"]
    assert truth["bone_cv_worst"] < 1e-5 and truth["penetration_max"] < 1e-5 and truth["foot_slide"] < 0.05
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


def test_negative_shifts_is_a_one_line_error(capsys):
    assert main(["eval", "--generated", "g", "--real", "r", "--shifts", "-2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["midget: error: --shifts must be 0 (off) or more, got -2"]
