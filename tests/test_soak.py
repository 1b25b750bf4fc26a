"""Soak: a minute and a half of simulated time of the live engine in virtual time, the short version
of `midget soak --hours 2 --accelerated` (whose figures are reported, not asserted).

What must hold however long the engine runs, and so already over minutes: the timeline
keeps exactly in step with the audio clock (zero drift at every checkpoint), nothing is
dropped in virtual time, one chunk per 8 frames of audio is generated, and resident
memory stops growing once warmed up.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from app.cli import main
from app.soak import SOAK_SR, _checkpoints, run_soak
from conftest import tiny_bundle
from midget.config import CODE_FRAMES, FPS


pytestmark = pytest.mark.usefixtures("one_torch_thread")  # conftest: the live engine runs one thread


def test_checkpoints_fall_on_the_chunk_grid():
    points = _checkpoints(300.0, 60.0, SOAK_SR, 512)
    chunk = SOAK_SR * CODE_FRAMES // FPS                       # 6400 samples at 48 kHz
    assert len(points) == 5 and all(p % 512 == 0 and p % chunk == 0 for p in points)
    assert all(abs(p / SOAK_SR - 60.0 * (k + 1)) < 0.27 for k, p in enumerate(points))
    assert _checkpoints(10.0, 600.0, SOAK_SR, 512) == [486400]       # 38 x 12800, past 10 s


@pytest.mark.slow
def test_minutes_of_soak_keep_time_and_memory():
    lines = []
    # 32 s = 120 x 12800 samples: checkpoints exactly on the grid, 240 chunks apart
    r = run_soak(96.0 / 3600, bundle=tiny_bundle(), report_every_s=32.0, say=lines.append)
    assert len(lines) == len(r.intervals) == 3
    assert r.simulated_s == 96.0
    assert [iv.steps for iv in r.intervals] == [240, 240, 240]        # 7.5 chunks per second
    assert r.steps == 720
    assert r.drift_frames == 0 and r.drift_max_frames == 0
    assert all(iv.drift_frames == 0 for iv in r.intervals)
    assert r.dropped == r.ring_dropped == r.gaps == r.errors == r.bad_chunks == 0
    assert r.growth_mb < 20.0, r.to_dict()
    assert np.isfinite([r.step_ms_p50, r.step_ms_p99, r.step_ms_max]).all()
    assert 0 < r.step_ms_p50 <= r.step_ms_p99 <= r.step_ms_max


def test_soak_command_prints_every_figure(tmp_path, capsys):
    from midget.bundle import save_bundle

    d = save_bundle(tiny_bundle(), tmp_path / "tiny")
    out = tmp_path / "soak.json"
    assert main(["soak", "--hours", "0.004", "--accelerated", "--bundle", str(d),
                 "--report-every", "0.1", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    for figure in ("simulated 0:00:1", "steps", "step time ms p50", "p99", "max",
                   "resident memory: start", "end", "drift against the audio clock: +0 frames",
                   "dropped chunks 0", f"model {d}"):
        assert figure in text, figure
    r = json.loads(out.read_text())
    assert r["drift_frames"] == 0 and r["dropped"] == 0 and len(r["intervals"]) == 3


def test_soak_model_is_the_default_or_says_it_is_random():
    from app.soak import soak_bundle
    from midget.bundle import available

    bundle, what = soak_bundle(None, "tiny")
    if "default" in available():
        assert what == "default" and bundle.name == "default"
    else:
        assert what == "tiny preset, random weights (no default model shipped)"
        assert bundle.cfg.preset == "tiny"
