"""The shipped ballroom model (midget/weights/ballroom): found by name, checksum verified,
Dance with Melody's four styles, the data it learned from and the citation in its info,
auto style on real ballroom songs, and the live `b` key reaches it."""

import numpy as np
import pytest

from conftest import dwm_song
from midget.bundle import WEIGHTS_DIR, available, load_bundle
from midget.options import GenerationOptions

BALLROOM = ("cha-cha", "rumba", "tango", "waltz")


def test_ballroom_model_is_shipped_verified_and_cites_its_data():
    assert available() == ["ballroom", "default"]
    files = list((WEIGHTS_DIR / "ballroom").iterdir())
    assert sum(f.stat().st_size for f in files) <= 25 * 1024 * 1024
    b = load_bundle("ballroom")  # verifies the sha256 of the weights
    assert set(BALLROOM) <= set(b.cfg.gpt.styles) and b.cfg.gpt.lookahead_codes == 0
    assert b.cfg.vqvae.pose == "rotations" and b.cfg.gpt.beat_dim > 0
    dwm = [s for s in b.info["sources"] if s.get("generator") == "midget.data.dwm"]
    assert len(dwm) == 1 and "Dance with Melody" in dwm[0]["source"]
    assert "Tang, Jia, Mao" in dwm[0]["licence"] and "ACM MM 2018" in dwm[0]["licence"]
    assert set(dwm[0]["minutes"]) == set(BALLROOM)


@pytest.mark.parametrize("folder, expected", [("DANCE_W_10", "waltz"), ("DANCE_C_4", "cha-cha")])
def test_ballroom_model_dances_a_test_song_in_its_style(folder, expected):
    """Two of the test split's songs (never trained on), 20 s after the dance starts: auto
    names the song's style by the end, and the dance is a body on the floor that moves."""
    from midget.generate import DanceSession, chunks_to_motion

    audio, sr = dwm_song(folder, 20.0)
    session = DanceSession(load_bundle("ballroom"), GenerationOptions(seed=0))
    chunks = session.push(audio, sr) + session.flush()
    assert chunks[-1].style == expected
    joints = chunks_to_motion(chunks).joints
    assert np.isfinite(joints).all() and abs(joints[..., 1].min()) < 0.05      # feet on the floor
    speed = np.linalg.norm(np.diff(joints[:, 1:] - joints[:, :1], axis=0), axis=-1).mean() * 60
    assert 0.05 < speed < 3.0                                                   # it dances, not noise


def _wait_for_load(app, seconds: float = 120.0) -> None:
    """Poll the live app until its model loader has finished."""
    import time
    deadline = time.monotonic() + seconds
    while app.loading and time.monotonic() < deadline:
        app.poll()
        time.sleep(0.02)


def test_live_b_key_cycles_to_the_ballroom_model(tmp_path):
    import soundfile as sf

    from app.live import LiveApp, LiveOptions
    from midget.audio.signals import click_track

    audio, _ = click_track(120, 2.0, 44100)
    sf.write(tmp_path / "song.wav", audio, 44100)
    app = LiveApp(LiveOptions(input=str(tmp_path / "song.wav"), playback=False))
    assert app.bundle.name == "default"
    try:
        app.on_key("next_bundle")
        assert app.loading == "ballroom"
        _wait_for_load(app)
        assert app.bundle.name == "ballroom" and app.hud().message.startswith("model ballroom")
        app.on_key("next_bundle")
        assert app.loading == "default"
        _wait_for_load(app)   # a load left running would build its model from torch's global
        assert app.bundle.name == "default"   # generator while the next test seeds it
    finally:
        app.engine.stop()
