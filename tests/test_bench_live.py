"""`midget bench live`, engine only and with the window open (the show as `midget live` runs it)."""

import numpy as np
import pytest
import soundfile as sf

from conftest import tiny_bundle
from midget.audio.signals import click_track
from midget.bundle import save_bundle
from midget.options import GenerationOptions


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    d = tmp_path_factory.mktemp("bench_live")
    save_bundle(tiny_bundle(), d / "bundle")
    audio, _ = click_track(120, 3.0, 44100)
    sf.write(d / "song.wav", audio, 44100)
    return d


def test_engine_bench_on_a_file_stops_at_the_seconds_asked(setup):
    from app.bench_live import bench_live

    r = bench_live(tiny_bundle(), options=GenerationOptions(dancers=2), seconds=1.0, path=str(setup / "song.wav"))
    assert r["sr"] == 44100 and r["dancers"] == 2 and 1.0 <= r["seconds"] < 1.5
    assert r["steps"] > 3 and np.isfinite(r["latency_ms_p99"]) and r["dropped"] == 0


@pytest.mark.gl
@pytest.mark.parametrize("window_process", [True, False])
def test_show_bench_reports_frames_latency_and_late_frames(setup, xvfb_display, monkeypatch, window_process):
    from app.bench_live import bench_show
    from app.live import LiveOptions

    monkeypatch.setenv("DISPLAY", xvfb_display)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    opts = LiveOptions(input=str(setup / "song.wav"), bundle=str(setup / "bundle"), playback=False,
                       width=160, height=120, fps=30.0, window_process=window_process)
    r = bench_show(opts, seconds=1.5)
    assert 1.5 <= r["seconds"] < 2.5 and r["window_process"] is window_process
    assert r["frames"] > 5 and 0 < r["fps"] <= 31.0          # paced at the 30 fps cap
    assert r["frame_ms_p50"] >= 30.0                          # no frame sooner than its deadline
    assert r["steps"] > 5 and np.isfinite(r["latency_ms_p99"]) and r["late_frames"] >= 0


@pytest.mark.gl
def test_bench_live_window_command_prints_each_row(setup, xvfb_display, monkeypatch, capsys):
    from app.cli import main

    monkeypatch.setenv("DISPLAY", xvfb_display)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["bench", "live", "--window", "--seconds", "1", "--bundle", str(setup / "bundle"),
                 "--input", str(setup / "song.wav"), "--dancers", "1,2", "--fps", "30"]) == 0
    out = capsys.readouterr().out
    assert "the show, window open" in out and "cap 30 fps" in out
    assert "1 dancer(s)" in out and "2 dancer(s)" in out and out.count("late frames") == 2


@pytest.mark.parametrize("args,match", [
    (["--fps", "0"], "--fps must be positive"),
    (["--gl-threads", "-1"], "--gl-threads must be 0 or more"),
    (["--dancers", "65"], "the live target runs 1 to 64 dancers"),
])
def test_bench_live_bad_options(args, match, capsys):
    from app.cli import main
    assert main(["bench", "live", *args]) == 2
    assert match in capsys.readouterr().err
