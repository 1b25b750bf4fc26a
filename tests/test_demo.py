import numpy as np
import pytest

from app.cli import main
from app.video import probe_video
from midget.data.synthetic import render_song, synth_dance


def test_synth_dance_is_the_render_song_track():
    a, sr, joints = synth_dance("pop", 3.0, seed=4)
    b, _ = render_song("pop", 3.0, seed=4)
    np.testing.assert_array_equal(a, b)
    assert sr == 30720 and joints.shape == (180, 24, 3) and abs(joints[..., 1].min()) < 0.01


@pytest.mark.gl
def test_demo_renders_a_video_on_a_server(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    out = tmp_path / "demo.mp4"
    assert main(["demo", "--seconds", "2", "-o", str(out)]) == 0
    info = probe_video(out)
    assert info["frames"] == 120 and info["has_audio"] and (info["width"], info["height"]) == (1280, 720)
    assert "wrote" in capsys.readouterr().out


def test_demo_bad_style_is_one_line(tmp_path, capsys):
    assert main(["demo", "--render", "--style", "polka", "-o", str(tmp_path / "x.mp4")]) == 2
    assert "unknown style 'polka'" in capsys.readouterr().err
