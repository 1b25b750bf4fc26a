"""The VJ's beat clock controls (midget/audio/beatcontrol.py): tap tempo, nudge, halve / double,
lock, reset and an external clock, on the frontend's features; the keys and the OSC input."""

import socket
import time

import numpy as np
import pytest

from midget.audio.beatcontrol import BeatControl, fit_taps
from midget.audio.features import BEAT_FLAG, MusicFrontend, bpm_of, column
from midget.audio.signals import click_track, sine
from midget.config import FeatureConfig
from midget.errors import MidgetError

SR = 30720
FPS = 60.0


def tone(seconds):
    """A steady tone above the silence gate with no onsets: nothing for a tracker to follow."""
    return sine(220.0, seconds, SR, 0.1)


def run(cfg, audio, commands, blocks=None, rng=None):
    """Features of `audio` with the stamped `commands` [(seconds, kind, value)], pushed whole
    or in random blocks."""
    fe = MusicFrontend(cfg)
    fe.control = BeatControl(FPS)
    for at, kind, value in commands:
        fe.control.command(kind, at * FPS, value)
    if blocks is None:
        return fe, fe.extract(audio, SR)
    fe.reset()
    out, i = [], 0
    while i < len(audio):
        n = int(rng.integers(1, blocks))
        out.append(fe.push(audio[i:i + n], SR))
        i += n
    out.append(fe.flush())
    return fe, np.concatenate(out)


def flags(cfg, F, after_s=0.0):
    f = np.flatnonzero(F[:, column(cfg, BEAT_FLAG)] > 0.5)
    return f[f >= after_s * FPS]


def taps(bpm, start_s, n=4):
    return [(start_s + i * 60.0 / bpm, "tap", None) for i in range(n)]


def test_fit_taps_known_answer():
    assert fit_taps([0, 30, 60, 90]) == pytest.approx((30.0, 90.0))
    p, last = fit_taps([0.0, 31.0, 59.0, 90.0])         # jittered taps: the least-squares line
    assert p == pytest.approx(29.8) and last == pytest.approx(89.7)


@pytest.mark.parametrize("tracker", ["pll", "grid"])
def test_taps_at_120_bpm_give_period_half_a_second_and_their_phase(tracker):
    cfg = FeatureConfig(beat_tracker=tracker)
    fe, F = run(cfg, tone(12.0), taps(120, 2.0))
    assert fe.control.source == "tapped"
    f = flags(cfg, F, 4.0)
    assert len(f) >= 14
    # 0.5 s apart, on the taps' grid (2.0, 2.5, ... s lie in frames 120, 150, ...); the loop
    # ("pll") still listens to the music and may move a beat by a frame
    slack = 0 if tracker == "grid" else 1
    assert np.all(np.abs(np.diff(f) - 30) <= slack) and abs(np.diff(f).mean() - 30) < 0.2
    assert np.all(np.abs((f + 15) % 30 - 15) <= slack)
    tempo = bpm_of(F[int(4 * FPS):, column(cfg, "tempo")])
    assert np.allclose(tempo, 120.0, atol=0.01 if tracker == "grid" else 1.0)


def test_external_clock_at_100_bpm_drives_the_flags_and_the_tempo_column():
    cfg = FeatureConfig(beat_tracker="pll")
    x, _ = click_track(128, 12.0, SR)                     # the music says 128; the clock 100
    fe, F = run(cfg, x, [(0.5, "bpm", 100.0), (1.0, "beat", None)])
    assert fe.control.source == "external"
    f = flags(cfg, F, 1.0)
    assert np.all(np.abs(np.diff(f) - 36) <= 1) and abs(np.diff(f).mean() - 36) < 0.1   # 0.6 s apart
    assert f[0] == 60                                      # the beat at 1.0 s
    assert np.allclose(bpm_of(F[60:, column(cfg, "tempo")]), 100.0, atol=1e-3)


def test_streaming_equals_offline_with_commands():
    cfg = FeatureConfig(beat_tracker="pll")
    x, _ = click_track(120, 10.0, SR)
    commands = [*taps(110, 1.0), (4.0, "nudge", 0.05), (5.0, "scale", 2.0), (6.5, "lock", None),
                (8.0, "reset", None), (9.0, "bpm", 90.0)]
    _, offline = run(cfg, x, commands)
    _, streamed = run(cfg, x, commands, blocks=3000, rng=np.random.default_rng(0))
    assert np.array_equal(offline, streamed)


def test_no_command_passes_the_tracker_through_bit_for_bit():
    cfg = FeatureConfig(beat_tracker="pll")
    x, _ = click_track(120, 8.0, SR)
    _, with_control = run(cfg, x, [])
    assert np.array_equal(with_control, MusicFrontend(cfg).extract(x, SR))


def test_nudge_halve_double_and_reset():
    cfg = FeatureConfig(beat_tracker="grid")
    x = tone(14.0)
    def grid(shift):                                        # the taps' beats from 3 s on, moved by `shift`
        return [f for f in range(60 + shift, 14 * 60, 30) if f >= 180]

    assert list(flags(cfg, run(cfg, x, taps(120, 1.0))[1], 3.0)) == grid(0)
    later = flags(cfg, run(cfg, x, [*taps(120, 1.0), (2.6, "nudge", 0.05)])[1], 3.0)
    assert list(later) == grid(3)                            # 50 ms = 3 frames later
    earlier = flags(cfg, run(cfg, x, [*taps(120, 1.0), (2.6, "nudge", -0.05)])[1], 3.0)
    assert list(earlier) == grid(-3)
    fe, F = run(cfg, x, [*taps(120, 1.0), (3.0, "scale", 2.0)])
    f = flags(cfg, F, 4.0)
    assert np.all(np.abs(np.diff(f) - 15) <= 1) and fe.control.status() == "tapped x2"
    fe, F = run(cfg, x, [*taps(120, 1.0), (3.0, "scale", 0.5)])
    assert np.all(np.diff(flags(cfg, F, 4.0)) == 60)
    assert np.allclose(bpm_of(F[int(4 * FPS):, column(cfg, "tempo")]), 60.0, atol=0.01)
    fe, F = run(cfg, x, [*taps(120, 1.0), (5.0, "reset", None)])
    assert fe.control.source == "tracker" and not fe.control.active


def test_lock_holds_the_tempo_and_a_second_lock_releases_it():
    cfg = FeatureConfig(beat_tracker="pll")
    x, _ = click_track(120, 12.0, SR)
    fe, F = run(cfg, x, [(6.0, "lock", None)])
    assert fe.control.source == "locked" and fe.control.status() == "locked"
    assert fe._pll._hold is not None                       # the loop follows the phase only
    tempo = bpm_of(F[int(7 * FPS):, column(cfg, "tempo")])
    assert np.ptp(tempo) == 0.0 and abs(tempo[0] - 120.0) < 2.0
    fe, _ = run(cfg, x, [(6.0, "lock", None), (8.0, "lock", None)])
    assert fe.control.source == "tracker" and fe._pll._hold is None


@pytest.mark.parametrize("commands, grid", [
    ([(0.5, "bpm", 100.0), (1.0, "beat", None)], (60, 36)),                     # external: 0.6 s from 1 s
    ([*taps(120, 1.0), (2.6, "nudge", 0.05), (3.0, "scale", 2.0)], (63, 15)),   # tapped (grid), x2, +50 ms
])
def test_handover_goes_on_with_the_clock_on_a_fresh_stream(commands, grid):
    """Another model's session takes over at 6 s: its clock goes on on the same beats."""
    cfg = FeatureConfig(beat_tracker="grid")
    x = tone(10.0)
    fe, F = run(cfg, x[:6 * SR], commands)
    first, period = grid
    assert all((f - first) % period == 0 for f in flags(cfg, F, 3.0))
    shift = -6 * FPS                                       # old stream frames -> the new stream's
    fe2, F2 = run(cfg, x[6 * SR:], [(f / FPS + shift / FPS, kind, v) for f, kind, v in fe.control.handover()])
    assert fe2.control.status() == fe.control.status()
    f2 = flags(cfg, F2) - shift
    assert len(f2) >= 4 * 60 // period and all((f - first) % period == 0 for f in f2)


def test_commands_are_checked():
    c = BeatControl()
    with pytest.raises(MidgetError, match="unknown command"):
        c.command("jump", 0)
    with pytest.raises(MidgetError, match="bpm must be"):
        c.command("bpm", 0, 1000.0)
    with pytest.raises(MidgetError, match="scale must be"):
        c.command("scale", 0, 3.0)


# ------------------------------------------------------------------ the OSC input

def test_osc_addresses_name_their_commands():
    from app.clock_osc import command_of, parse_listen

    assert command_of("/clock/bpm", (100.0,)) == ("bpm", 100.0)
    assert command_of("/tempo", (128,)) == ("bpm", 128.0)
    assert command_of("/composition/tempocontroller/tempo", (1 / 6,)) == pytest.approx(("bpm", 100.0))
    assert command_of("/deck1/beat", ()) == ("beat", None)
    assert command_of("/beat", (0,)) is None                        # a pulse going down
    assert command_of("/clock/tap", (1,)) == ("tap", None)
    assert command_of("/clock/nudge", (-0.02,)) == ("nudge", -0.02)
    assert command_of("/clock/halve", ()) == ("scale", 0.5)
    assert command_of("/clock/reset", ()) == ("reset", None)
    with pytest.raises(MidgetError, match="not a beat clock address"):
        command_of("/composition/layers/1/video/opacity", (0.5,))
    assert parse_listen("9000") == ("0.0.0.0", 9000)
    assert parse_listen("127.0.0.1:9001") == ("127.0.0.1", 9001)
    with pytest.raises(MidgetError, match="--clock-osc"):
        parse_listen("nine")


def _send(port, address, *args):
    from pythonosc.udp_client import SimpleUDPClient

    SimpleUDPClient("127.0.0.1", port).send_message(address, list(args))


def _wait(cond, seconds=5.0):
    deadline = time.monotonic() + seconds
    while not cond() and time.monotonic() < deadline:
        time.sleep(0.01)
    return cond()


def test_osc_over_loopback_reaches_the_commands():
    from app.clock_osc import ClockOSC

    got = []
    osc = ClockOSC("127.0.0.1:0", lambda kind, value: got.append((kind, value)))
    try:
        port = osc.address[1]
        for msg in (("/clock/bpm", 100.0), ("/clock/beat",), ("/clock/tap", 1), ("/clock/double",),
                    ("/nope", 1.0), ("/clock/bpm", 5000.0)):
            _send(port, *msg)
        assert _wait(lambda: osc.received + osc.errors >= 6)
    finally:
        osc.close()
    assert got[:4] == [("bpm", 100.0), ("beat", None), ("tap", None), ("scale", 2.0)]
    assert osc.errors == 1 and "not a beat clock address" in osc.last_error
    assert got[4] == ("bpm", 5000.0)                      # the range is the engine's to refuse


def test_osc_clock_at_100_bpm_drives_the_engines_beat_clock():
    """An external clock over loopback UDP: the engine's frontend flags every 0.6 s at 100 BPM."""
    from conftest import tiny_bundle

    from app.audio_input import ArraySource
    from app.clock_osc import ClockOSC
    from app.engine import Engine

    x, _ = click_track(128, 10.0, 44100)
    engine = Engine(tiny_bundle(), ArraySource(x, 44100))
    seen = []
    push = engine.session.frontend.push
    engine.session.frontend.push = lambda s, sr: (lambda F: (seen.append(F), F)[1])(push(s, sr))
    osc = ClockOSC("127.0.0.1:0", lambda kind, value: engine.clock_command(kind, value))
    try:
        _send(osc.address[1], "/clock/bpm", 100.0)
        _send(osc.address[1], "/clock/beat", 1)
        assert _wait(lambda: osc.received >= 2)
    finally:
        osc.close()
    engine.run_virtual()
    F = np.concatenate(seen)
    cfg = engine.bundle.cfg.features
    f = np.flatnonzero(F[:, column(cfg, BEAT_FLAG)] > 0.5)
    # the beat at frame 0 falls before the first click (silence holds flags back): then every 0.6 s
    assert f[0] in (0, 36) and np.all(np.abs(np.diff(f) - 36) <= 1) and abs(np.diff(f).mean() - 36) < 0.1
    assert engine.beat_control.source == "external" and engine.stats.bpm == pytest.approx(100.0, abs=1e-3)


# ------------------------------------------------------------------ the keys

def test_keys_drive_the_clock_and_help_lists_them(tmp_path):
    import soundfile as sf
    from conftest import tiny_bundle

    from app.hud import HELP_LINES, HUD_LINES, status_line
    from app.live import LiveApp, LiveOptions
    from app.window import KEY_ACTIONS
    from midget.bundle import save_bundle

    assert {KEY_ACTIONS[k] for k in "t,.jkl0"} == {"tap", "nudge_earlier", "nudge_later", "halve", "double",
                                                   "lock", "clock_reset"}
    keys = " ".join(k for k, _ in HELP_LINES)
    assert all(k in keys for k in ("t", ", / .", "j / k / l", "0"))
    assert "clock" in dict(HUD_LINES)
    save_bundle(tiny_bundle(), tmp_path / "bundle")
    x, _ = click_track(120, 6.0, 44100)
    sf.write(tmp_path / "song.wav", x, 44100)
    app = LiveApp(LiveOptions(input=str(tmp_path / "song.wav"), bundle=str(tmp_path / "bundle"), playback=False))
    eng = app.engine
    eng.run_virtual(until_s=1.0)
    for _ in range(3):                                    # three taps 0.5 s apart on the audio clock
        app.on_key("tap")
        eng.run_virtual(until_s=eng.audio_time + 0.5)
    eng.run_virtual(until_s=eng.audio_time + 0.2)
    assert eng.beat_control.source == "tapped" and "clock tapped" in status_line(app.hud())
    assert eng.beat_control._ref_period == pytest.approx(30.0, abs=0.6)
    app.on_key("double")
    app.on_key("nudge_later")
    eng.run_virtual(until_s=eng.audio_time + 0.2)
    assert app.hud().clock == "tapped x2 +10 ms"
    app.on_key("clock_reset")
    eng.run_virtual(until_s=eng.audio_time + 0.2)
    assert app.hud().clock == "tracker"


def test_another_models_engine_inherits_the_external_clock():
    """A model switch mid-show (app/live.py): the new engine's clock goes on at 100 BPM on the
    same beats, without another OSC message."""
    from conftest import tiny_bundle

    from app.audio_input import ArraySource
    from app.engine import Engine

    x, _ = click_track(128, 8.0, 44100)
    source = ArraySource(x, 44100)
    old = Engine(tiny_bundle(), source)
    old.clock_command("bpm", 100.0, at_s=0.5)
    old.clock_command("beat", None, at_s=1.0)
    old.run_virtual(until_s=4.0)
    old.stop()
    new = Engine(tiny_bundle(), source)
    start = new._stream_start / 44100                      # seconds of the old stream
    seen = []
    push = new.session.frontend.push
    new.session.frontend.push = lambda s, sr: (lambda F: (seen.append(F), F)[1])(push(s, sr))
    new.inherit_clock(old)
    new.run_virtual()
    cfg = new.bundle.cfg.features
    f = np.flatnonzero(np.concatenate(seen)[:, column(cfg, BEAT_FLAG)] > 0.5) + start * FPS
    assert new.beat_control.source == "external" and len(f) >= 5
    assert np.all(np.abs((f - 60 + 18) % 36 - 18) <= 1)    # on the old clock's beats: 1.0 s + k 0.6 s
