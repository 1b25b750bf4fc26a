"""Style control: the name -> style mapping, the style-conditioned GPT, `auto` from the music,
DanceSession / generate with a style, and a tiny end-to-end `train gpt --styles`."""

import dataclasses
import json

import numpy as np
import pytest
import torch

from conftest import dwm_song, tiny_bundle
from midget import style as S
from midget.audio.signals import click_track
from midget.config import FeatureConfig, GPTConfig, ModelConfig, preset
from midget.data import genres as G
from midget.errors import MidgetError
from midget.generate import DanceSession, chunks_to_motion, generate
from midget.models.gpt import CrossCondGPT, count_parameters
from midget.options import GenerationOptions

STYLES = ("house", "waltz", "hiphop")


# ----------------------------------------------------------------------------- names

def test_style_of_reads_every_corpus_genre_code():
    assert G.style_of("gHS_sBM_cAll_d08_mHS0000_ch01") == "house"
    assert G.style_of("gWZ_sBM_cAll_d03_mWZ0006_ch02") == "waltz"
    assert G.style_of("gDC_sFM_cAll_d00_mDC04_ch04") == "cha-cha"          # Dance with Melody
    assert G.style_of("gDT_sFM_cAll_d00_mDT05p1_ch05") == "tango"
    assert G.style_of("gDW_sFM_cAll_d00_mDW05_ch05") == "waltz"
    assert G.style_of("gBR_sBM_cAll_d04_mBR0_ch01") == "breaking"          # AIST++
    assert G.style_of("gMH_sFM_cAll_d22_mMH3_ch04") == "middle-hip-hop"
    assert G.style_of("gSA_sFM_cAll_d60_mSA01_ch01") == "salsa"            # CMU salsa import
    assert G.style_of("gM1DR_sFM_cAll_d00_mM1DR02_ch02") == "rumba"        # a mix's source tag
    assert G.corpus_styles(["gHS_sBM_cAll_d08_mHS0000_ch01", "gDW_sFM_cAll_d00_mDW05_ch05",
                            "gHS_sBM_cAll_d02_mHS0000_ch02"]) == ("house", "waltz")


def test_the_table_follows_the_corpora_it_names():
    from midget.data import dwm
    from midget.data.synth.music import STYLE_SPECS
    table = G.genre_styles()
    assert {table[s.code] for s in STYLE_SPECS.values()} == set(STYLE_SPECS)
    assert [table[dwm.GENRES[k]] for k in "CRTW"] == ["cha-cha", "rumba", "tango", "waltz"]
    assert G.style_of(dwm.sequence_name("R", 3)) == "rumba"


def test_unknown_genre_and_unknown_style_are_one_line_errors():
    with pytest.raises(MidgetError, match="genre code 'XX' names no style; known codes: BB, BR"):
        G.style_of("gXX_sBM_cAll_d01_mXX0001_ch01")
    with pytest.raises(MidgetError, match=r"unknown style 'tango'; this bundle knows house, waltz, hiphop \(or auto\)"):
        S.check_style("tango", STYLES)
    with pytest.raises(MidgetError, match="--style waltz: this bundle has no styles"):
        S.check_style("waltz", ())
    assert S.check_style("auto", ()) == "auto" and S.check_style(None, ()) is None


# ----------------------------------------------------------------------------- model

def _gpt(**kw) -> CrossCondGPT:
    torch.manual_seed(0)
    return CrossCondGPT(dataclasses.replace(preset("tiny").gpt, **kw)).eval()


def test_a_config_saved_without_styles_loads_as_none_and_the_model_is_unchanged():
    saved = ModelConfig().to_dict()
    del saved["gpt"]["styles"]
    assert ModelConfig.from_dict(saved).gpt.styles == ()
    assert ModelConfig.from_dict(json.loads(json.dumps(dataclasses.replace(
        ModelConfig(), gpt=GPTConfig(styles=("a", "b"))).to_dict()))).gpt.styles == ("a", "b")
    plain, styled = _gpt(), _gpt(styles=STYLES)
    assert not hasattr(plain, "style_emb")
    C = plain.cfg.n_embd
    assert count_parameters(styled) - count_parameters(plain) == len(STYLES) * C
    # the other weights initialise exactly as without styles (the embedding is drawn last)
    sd = styled.state_dict()
    for k, v in plain.state_dict().items():
        torch.testing.assert_close(sd[k], v, rtol=0, atol=0)


def test_style_is_added_to_every_music_token_in_forward_and_step():
    g = _gpt(styles=STYLES)
    with torch.no_grad():
        g.style_emb.weight.normal_(0, 1.0)
    gen = torch.Generator().manual_seed(1)
    B, T = 2, 3 * g.cfg.context
    music = torch.randn(B, T, g.cfg.music_dim, generator=gen)
    up = torch.randint(0, 32, (B, T), generator=gen)
    down = torch.randint(0, 32, (B, T), generator=gen)
    style = torch.tensor([0, 2])
    with torch.no_grad():
        full_up, full_down = g(music, up, down, style)
        per_step = g(music, up, down, style[:, None].expand(B, T))
        other = g(music, up, down, torch.tensor([1, 2]))[0]
    torch.testing.assert_close(per_step[0], full_up, rtol=0, atol=0)
    assert (other[0] - full_up[0]).abs().max() > 0.05           # dancer 0's style changed its logits
    torch.testing.assert_close(other[1], full_up[1], rtol=0, atol=0)   # dancer 1's did not change
    cache = g.init_cache(B)
    steps = [g.step(cache, music[:, t], up[:, t], down[:, t], style) for t in range(T)]
    torch.testing.assert_close(torch.stack([s[0] for s in steps], 1), full_up, rtol=0, atol=1e-4)
    torch.testing.assert_close(torch.stack([s[1] for s in steps], 1), full_down, rtol=0, atol=1e-4)


def test_style_inputs_are_checked():
    g, plain = _gpt(styles=STYLES), _gpt()
    music, codes = torch.randn(1, 4, 32), torch.zeros(1, 4, dtype=torch.long)
    with pytest.raises(MidgetError, match=r"style-conditioned \(house, waltz, hiphop\): give a style index"):
        g(music, codes, codes)
    with pytest.raises(MidgetError, match="style indices must lie in 0..2"):
        g(music, codes, codes, torch.tensor([3]))
    with pytest.raises(MidgetError, match="this GPT has no styles; a style index is refused"):
        plain(music, codes, codes, torch.tensor([0]))
    with pytest.raises(MidgetError, match="styles must be distinct non-empty names"):
        _gpt(styles=("a", "a"))


def test_the_pose_regression_gpt_takes_a_style_too():
    from midget.models.pose_regressor import DOWN_CHUNK, UP_CHUNK, PoseRegressionGPT
    torch.manual_seed(0)
    g = PoseRegressionGPT(dataclasses.replace(preset("tiny").gpt, styles=STYLES)).eval()
    music = torch.randn(1, 5, 32)
    up, down = torch.randn(1, 5, UP_CHUNK), torch.randn(1, 5, DOWN_CHUNK)
    with torch.no_grad():
        a = g(music, up, down, torch.tensor([0]))[0]
        b = g(music, up, down, torch.tensor([1]))[0]
    assert a.shape == (1, 5, UP_CHUNK) and (a - b).abs().max() > 0


# ----------------------------------------------------------------------------- auto

def accented_clicks(bpm: float, meter: int, seconds: float, sr: int = 30720) -> np.ndarray:
    """A click on every beat, the bar's first one (every `meter`-th) three times as loud."""
    loud, _ = click_track(bpm / meter, seconds, sr, freq=200.0, amplitude=0.9)
    soft, _ = click_track(bpm, seconds, sr, freq=200.0, amplitude=0.3)
    return np.clip(loud + soft, -1, 1)


def features(audio: np.ndarray, sr: int) -> np.ndarray:
    from midget.audio.features import MusicFrontend
    fe = MusicFrontend(FeatureConfig())
    return np.concatenate([fe.push(audio, sr), fe.flush()])


def follow(frames: np.ndarray, styles) -> S.StyleFollower:
    f = S.StyleFollower(FeatureConfig(), styles)
    for i in range(0, len(frames), 8):
        f.note(frames[i:i + 8])
    return f


BALLROOM = ("cha-cha", "rumba", "tango", "waltz")


def test_auto_hears_three_four_against_four_four_clicks():
    waltz = features(accented_clicks(96, 3, 16.0), 30720)
    four = features(accented_clicks(120, 4, 16.0), 30720)
    assert S.tempo_and_meter(waltz[-720:], FeatureConfig()) == (pytest.approx(96, abs=2), 3)
    assert S.tempo_and_meter(four[-720:], FeatureConfig()) == (pytest.approx(120, abs=2), 4)
    assert follow(waltz, BALLROOM).style == "waltz"
    assert follow(four, BALLROOM).style == "cha-cha"
    assert follow(waltz, STYLES).style == "waltz"                       # the synthetic styles
    assert follow(four, STYLES).style == "house"


def test_auto_picks_by_tempo_and_meter():
    assert S.pick_style(86, 3, BALLROOM) == "waltz"
    assert S.pick_style(124, 4, BALLROOM) == "cha-cha"
    assert S.pick_style(100, 4, BALLROOM) == "rumba"
    assert S.pick_style(130, 4, BALLROOM) == "tango"
    assert S.pick_style(0, None, BALLROOM) == "cha-cha"                 # nothing heard: the first
    with pytest.raises(MidgetError, match=r"none of this bundle's styles \(krump\) has one"):
        S.pick_style(120, 4, ("krump",))


@pytest.mark.parametrize("folder, expected", [("DANCE_W_3", "waltz"), ("DANCE_C_4", "cha-cha")])
def test_auto_on_real_ballroom_songs(folder, expected):
    """A waltz and a cha-cha of Dance with Melody, 20 s after the dance starts."""
    audio, sr = dwm_song(folder, 20.0)
    f = follow(features(audio, sr), BALLROOM)
    assert f.style == expected, (f.bpm, f.meter)


# ----------------------------------------------------------------------------- session

@pytest.fixture(scope="module")
def styled():
    b = tiny_bundle(styles=STYLES)
    with torch.no_grad():   # random weights: make the style matter as a trained one would
        b.gpt.style_emb.weight.normal_(0, 2.0)
    return b


@pytest.fixture(scope="module")
def song():
    return accented_clicks(96, 3, 6.0), 30720


def test_a_known_style_changes_the_dance_on_the_same_seed(styled, song):
    audio, sr = song
    house = generate(styled, audio, sr, options=GenerationOptions(seed=1, style="house", temperature=0))
    waltz = generate(styled, audio, sr, options=GenerationOptions(seed=1, style="waltz", temperature=0))
    again = generate(styled, audio, sr, options=GenerationOptions(seed=1, style="house", temperature=0))
    np.testing.assert_array_equal(again.codes_up, house.codes_up)
    assert (house.codes_up != waltz.codes_up).mean() > 0.3
    assert not np.allclose(house.joints, waltz.joints)


def test_unknown_styles_are_refused(styled, song):
    with pytest.raises(MidgetError, match=r"unknown style 'tango'; this bundle knows house, waltz, hiphop"):
        DanceSession(styled, GenerationOptions(style="tango"))
    with pytest.raises(MidgetError, match="this bundle has no styles"):
        DanceSession(tiny_bundle(), GenerationOptions(style="house"))
    s = DanceSession(styled, GenerationOptions(style="house"))
    with pytest.raises(MidgetError, match="unknown style 'salsa'"):
        s.set_style("salsa")
    assert s.style == "house"


def test_a_bundle_without_styles_dances_as_before_with_auto(song):
    audio, sr = song
    b = tiny_bundle()
    plain = generate(b, audio, sr, options=GenerationOptions(seed=2))
    auto = generate(b, audio, sr, options=GenerationOptions(seed=2, style="auto"))
    np.testing.assert_array_equal(auto.joints, plain.joints)
    assert DanceSession(b, GenerationOptions(style="auto")).style is None


def test_auto_follows_the_music_and_streams_bit_for_bit(styled, song):
    audio, sr = song
    offline = generate(styled, audio, sr, options=GenerationOptions(seed=3, style="auto"))
    s = DanceSession(styled, GenerationOptions(seed=3))                       # None = auto on a styled bundle
    assert s.auto_style and s.style == "house"             # nothing heard yet: the first style
    chunks, i = [], 0
    for n in np.random.default_rng(0).integers(1, 9000, size=40):
        chunks += s.push(audio[i:i + n], sr)
        i += n
    chunks += s.push(audio[i:], sr) + s.flush()
    m = chunks_to_motion(chunks, frames=offline.frames)
    np.testing.assert_array_equal(m.joints, offline.joints)
    assert s.style == "waltz" and s.follower.meter == 3 and s.follower.bpm == pytest.approx(96, abs=2)


def test_set_style_changes_the_style_from_the_next_step(styled, song):
    audio, sr = song
    ref = DanceSession(styled, GenerationOptions(seed=4, style="house", temperature=0))
    switched = DanceSession(styled, GenerationOptions(seed=4, style="house", temperature=0))
    half = len(audio) // 2
    a, b = ref.push(audio[:half], sr), switched.push(audio[:half], sr)
    switched.set_style("hiphop")
    assert switched.style == "hiphop" and not switched.auto_style
    a2, b2 = ref.push(audio[half:], sr), switched.push(audio[half:], sr)
    assert all(np.array_equal(x.codes_up, y.codes_up) for x, y in zip(a, b))
    assert any(not np.array_equal(x.codes_up, y.codes_up) for x, y in zip(a2, b2))
    switched.set_style("auto")
    assert switched.auto_style and switched.style == "waltz"   # the follower heard it all along


# ----------------------------------------------------------------------------- training

def test_train_gpt_with_styles_end_to_end(tmp_path):
    """synthetic:6x8 (3 songs: house, hiphop, breakbeat), stage 1 and stage 2 for 2 steps with
    --styles; the bundle records the corpus's styles, and dances in each."""
    from app.cli import main
    from midget.bundle import load_bundle
    from midget.data.paired import load_paired
    from midget.train.vqvae import train_vqvae

    cache = tmp_path / "cache"
    train_vqvae("tiny", "synthetic:6x8", tmp_path / "vq", steps=2, cache_dir=cache, progress=False)
    assert main(["train", "gpt", "--vqvae", str(tmp_path / "vq"), "--data", "synthetic:6x8", "--out",
                 str(tmp_path / "gpt"), "--steps", "2", "--styles", "--cache", str(cache), "--no-progress"]) == 0
    b = load_bundle(tmp_path / "gpt" / "bundle")
    assert b.cfg.gpt.styles == ("breakbeat", "hiphop", "house")
    meta = json.loads((tmp_path / "gpt" / "bundle" / "bundle.json").read_text())
    assert meta["config"]["gpt"]["styles"] == ["breakbeat", "hiphop", "house"]
    assert meta["info"]["sources"] == [{"name": "synthetic-6x8s-seed0", "generator": "midget.data.synthetic"}]
    root = next(cache.glob("synthetic-6x8s-seed0"))
    train = load_paired(root, "train", 136, 16, b.cfg.features, styles=b.cfg.gpt.styles)
    style = train.sample(4, torch.Generator().manual_seed(0), with_style=True)[4]
    want = [b.cfg.gpt.styles.index(G.style_of(n)) for n in train.motion.names]
    assert style.tolist() == [want[0]] * 4 and len(set(want)) == 1     # one training song
    audio, sr = accented_clicks(120, 4, 3.0), 30720
    dances = {s: generate(b, audio, sr, options=GenerationOptions(seed=0, style=s, temperature=0)) for s in b.cfg.gpt.styles}
    assert all(m.joints.shape == (180, 24, 3) and np.isfinite(m.joints).all() for m in dances.values())
    with pytest.raises(MidgetError, match="unknown style 'waltz'; this bundle knows breakbeat, hiphop, house"):
        generate(b, audio, sr, options=GenerationOptions(style="waltz"))


# ----------------------------------------------------------------------------- CLI and live

@pytest.fixture(scope="module")
def styled_dir(styled, tmp_path_factory):
    from midget.bundle import save_bundle
    d = tmp_path_factory.mktemp("styled")
    save_bundle(tiny_bundle(), d / "plain")
    return save_bundle(styled, d / "styled")


def test_generate_command_takes_a_style_and_refuses_unknown_ones(styled, styled_dir, song, tmp_path, capsys):
    import soundfile as sf

    from app.cli import main
    audio, sr = song
    sf.write(tmp_path / "song.wav", audio, sr, subtype="FLOAT")
    out = tmp_path / "d.npz"
    assert main(["generate", str(tmp_path / "song.wav"), "-o", str(out), "--bundle", str(styled_dir),
                 "--style", "hiphop", "--seed", "5"]) == 0
    with np.load(out) as z:
        np.testing.assert_array_equal(z["codes_up"], generate(styled, audio, sr, options=GenerationOptions(seed=5, style="hiphop")).codes_up)
    capsys.readouterr()
    for bundle, style, msg in ((styled_dir, "tango", "unknown style 'tango'; this bundle knows house, waltz, hiphop"),
                               (styled_dir.parent / "plain", "house", "--style house: this bundle has no styles")):
        assert main(["render", str(tmp_path / "song.wav"), "-o", str(tmp_path / "v.mp4"), "--bundle", str(bundle),
                     "--style", style]) == 2
        err = capsys.readouterr().err.strip()
        assert msg in err and "\n" not in err


def test_hud_shows_the_style():
    from app.hud import HELP_LINES, HudState, status_line
    assert "style waltz (auto)" in status_line(HudState(style="waltz", style_auto=True))
    assert "style house   " in status_line(HudState(style="house")) + "   "
    assert "style" not in status_line(HudState())
    assert ("y", "next dance style (auto, then each)") in HELP_LINES


def test_live_y_key_cycles_the_styles_and_the_recording_notes_them(styled_dir, song, tmp_path):
    import soundfile as sf

    from app.live import LiveApp, LiveOptions
    from app.window import KEY_ACTIONS
    assert KEY_ACTIONS["y"] == "next_style"
    audio, sr = song
    sf.write(tmp_path / "song.wav", audio, sr, subtype="FLOAT")
    opts = LiveOptions(dance=GenerationOptions(style="waltz"), input=str(tmp_path / "song.wav"), bundle=str(styled_dir), playback=False, record=str(tmp_path / "rec"))
    app = LiveApp(opts)
    assert app.hud().style == "waltz" and not app.hud().style_auto
    app.start_recording()
    app.engine.run_virtual(until_s=2.0)
    app.on_key("next_style")                     # waltz -> hiphop
    assert (app.dance_style, app.hud().message, app.hud().style) == ("hiphop", "style hiphop", "hiphop")
    app.engine.run_virtual(until_s=3.0)
    app.on_key("next_style")                     # -> auto: the follower has heard 3 s (less than 4)
    assert app.dance_style == "auto" and app.hud().style_auto and app.hud().style == "house"
    app.engine.run_virtual()
    assert app.hud().style == "waltz"            # the 3/4 clicks, once 4 s are heard
    for want in ("house", "waltz", "hiphop", "auto"):
        app.on_key("next_style")
        assert app.dance_style == want
    app.stop_recording()
    rec = app._recorders[0]
    assert rec.wait(30) and not rec.error
    manifest = json.loads((rec.dir / "manifest.json").read_text())
    assert manifest["style"] == "waltz" and manifest["styles"] == list(STYLES)
    assert (manifest["smooth"], manifest["foot_lock"], manifest["beat_guide"]) == (0.5, True, 4)   # the live defaults
    changes = manifest["style_changes"]
    assert [c["style"] for c in changes] == ["waltz", "hiphop", "house", "waltz"]
    # the first chunk, the first after 2 s and after 3 s of audio (lookahead 0: chunk t is made
    # once chunk t - 1 is heard), and the first auto could name from 4 s (240 frames) of music
    assert [c["chunk"] for c in changes] == [0, 16, 23, 30]
    with pytest.raises(MidgetError, match="unknown style 'salsa'"):
        LiveApp(LiveOptions(dance=GenerationOptions(style="salsa"), input=str(tmp_path / "song.wav"), bundle=str(styled_dir), playback=False))
    plain = LiveApp(LiveOptions(input=str(tmp_path / "song.wav"), bundle=str(styled_dir.parent / "plain"),
                                playback=False))
    plain.on_key("next_style")
    assert "has no styles" in plain.hud().message and plain.hud().style is None


def test_the_shipped_model_has_no_styles_and_refuses_a_name():
    from midget.bundle import available, load_bundle
    if "default" not in available():
        pytest.skip("no shipped default model in midget/weights")
    b = load_bundle("default", verify=False)
    assert b.cfg.gpt.styles == () and not hasattr(b.gpt, "style_emb")
    with pytest.raises(MidgetError, match="--style waltz: this bundle has no styles"):
        DanceSession(b, GenerationOptions(style="waltz"))
    assert DanceSession(b, GenerationOptions(style="auto")).style is None
