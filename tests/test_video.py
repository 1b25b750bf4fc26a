"""Video export checks: real H.264 files written through the bundled ffmpeg, read back.

Each export renders a known motion headless, and the test reads the file back
with the same ffmpeg: stream layout (duration, frame count, size, codecs), the
song's tone in the audio track, and the dancer's colour where the test itself
projects the pelvis in a decoded frame. Bad paths and sizes must fail with one
line before anything is rendered, and a render that fails midway must leave no
file behind.
"""

from __future__ import annotations

import subprocess

import numpy as np
import pytest
import soundfile as sf

from app.hud import HudState
from app.render_bench import demo_motion
from app.renderer import Camera, Palette
from app.video import (camera_targets, ffmpeg_exe, follow_path, partial_path, probe_video,
                       render_video)
from midget.errors import MidgetError

RED = (0.9, 0.1, 0.1)
KEY_GREEN = (0.0, 0.8, 0.0)
TONE_HZ = 440.0


def travelling_dance(frames: int, metres: float) -> np.ndarray:
    """The demo dance (feet on y = 0) moving `metres` along +x over `frames` frames at 60 fps."""
    base = demo_motion()
    joints = np.concatenate([base] * (frames // len(base) + 1))[:frames].copy()
    joints[..., 0] += np.linspace(0.0, metres, frames)[:, None]
    return joints


def write_tone(path, seconds: float, sr: int = 44100) -> None:
    t = np.arange(int(seconds * sr)) / sr
    sf.write(path, 0.4 * np.sin(2 * np.pi * TONE_HZ * t), sr, subtype="PCM_16")


def decode_frame(path, index: int, width: int, height: int) -> np.ndarray:
    """Frame `index` of a video as (H, W, 3) uint8, decoded by the bundled ffmpeg."""
    out = subprocess.run([ffmpeg_exe(), "-hide_banner", "-loglevel", "error", "-i", str(path),
                          "-vf", f"select=eq(n\\,{index})", "-frames:v", "1", "-f", "rawvideo",
                          "-pix_fmt", "rgb24", "-"], capture_output=True, check=True).stdout
    return np.frombuffer(out, dtype=np.uint8).reshape(height, width, 3)


def decode_audio(path, sr: int = 44100) -> np.ndarray:
    out = subprocess.run([ffmpeg_exe(), "-hide_banner", "-loglevel", "error", "-i", str(path),
                          "-map", "0:a:0", "-f", "s16le", "-ac", "1", "-ar", str(sr), "-"],
                         capture_output=True, check=True).stdout
    return np.frombuffer(out, dtype="<i2").astype(np.float64) / 32768.0


def pelvis_pixel(joints: np.ndarray, frame: int, size: tuple[int, int], palette: Palette) -> np.ndarray:
    """Pixel (x, y) of the pelvis in `frame`, from the camera the export uses."""
    w, h = size
    cam = Camera()
    cam.frame_row(1, palette.spacing, w / h)
    tx, tz = camera_targets(joints[None].astype(np.float64), 60.0, palette.spacing)[frame]
    cam.target = (tx, 0.9, tz)
    return cam.project(joints[frame, 0], w, h)


def cos_sim(pixels: np.ndarray, color) -> np.ndarray:
    c = np.asarray(color, dtype=np.float64)
    p = pixels.astype(np.float64)
    return (p @ c) / (np.linalg.norm(p, axis=-1) * np.linalg.norm(c) + 1e-9)


# ----------------------------------------------------------------------------- pure functions

def test_follow_path_has_no_lag_and_holds_the_ends():
    fps = 60.0
    t = np.arange(600) / fps
    ramp = np.stack([1.5 * t, -0.5 * t], -1)  # walking at constant speed
    smooth = follow_path(ramp, fps, sigma_s=0.5)
    # Away from the ends a centred Gaussian reproduces a straight line exactly: no lag.
    assert np.allclose(smooth[120:-120], ramp[120:-120], atol=1e-9)
    # A step becomes a monotone ease centred on the step, starting and ending at rest.
    step = np.zeros((600, 2))
    step[300:] = 1.0
    eased = follow_path(step, fps, sigma_s=0.5)[:, 0]
    assert (np.diff(eased) >= -1e-12).all()
    assert np.isclose(eased[299] + eased[300], 1.0) and abs(eased[0]) < 1e-6 and abs(eased[-1] - 1) < 1e-6


# ----------------------------------------------------------------------------- exports

@pytest.mark.gl
def test_small_video_with_song_round_trips(tmp_path):
    size, frames = (320, 240), 120
    palette = Palette(floor_y=0.0, background=KEY_GREEN)
    joints = travelling_dance(frames, metres=1.5)
    song = tmp_path / "song.wav"
    write_tone(song, 3.0)  # longer than the video: must be trimmed to 2 s
    out = tmp_path / "dance.mp4"
    res = render_video(joints, out, audio_path=song, size=size, colors=[RED], palette=palette,
                       progress=False, hud=HudState(bpm=120.0))
    assert out.is_file() and not partial_path(out).exists()
    assert res["frames"] == frames and res["duration"] == 2.0

    info = probe_video(out)
    assert info["frames"] == frames and info["fps"] == 60.0
    assert (info["width"], info["height"]) == size
    assert abs(info["duration"] - 2.0) < 0.05
    assert info["video_codec"] == "h264" and info["pix_fmt"] == "yuv420p"
    assert info["has_audio"] and info["audio_codec"] == "aac"

    audio = decode_audio(out)
    assert abs(len(audio) / 44100 - 2.0) < 0.05
    spectrum = np.abs(np.fft.rfft(audio * np.hanning(len(audio))))
    assert abs(np.argmax(spectrum) * 44100 / len(audio) - TONE_HZ) < 2.0

    # The camera follows: the pelvis stays near the middle although the dancer travels
    # 1.5 m, and the decoded frame shows the dancer's colour there.
    for frame in (10, frames - 10):
        x, y = pelvis_pixel(joints, frame, size, palette)
        assert abs(x - size[0] / 2) < size[0] / 6
        img = decode_frame(out, frame, *size)
        patch = img[int(y) - 1:int(y) + 2, int(x) - 1:int(x) + 2].reshape(-1, 3)
        assert (cos_sim(patch, RED) > 0.95).all(), patch
    corner = decode_frame(out, 0, *size)[:8, -8:].reshape(-1, 3).astype(int)
    assert np.abs(corner - np.round(np.array(KEY_GREEN) * 255)).max() < 12  # background


@pytest.mark.gl
def test_720p_video_without_audio(tmp_path):
    out = tmp_path / "hd.mp4"
    render_video(travelling_dance(60, 0.3), out, size=(1280, 720), progress=False)
    info = probe_video(out)
    assert info["frames"] == 60 and (info["width"], info["height"]) == (1280, 720)
    assert abs(info["duration"] - 1.0) < 0.05 and not info["has_audio"] and info["audio_codec"] is None


# ----------------------------------------------------------------------------- errors

def one_line_error(call) -> str:
    with pytest.raises(MidgetError) as err:
        call()
    msg = str(err.value)
    assert "\n" not in msg
    return msg


def test_unwritable_output_gives_one_line(tmp_path):
    joints = travelling_dance(4, 0.0)
    missing = tmp_path / "no_such_dir" / "out.mp4"
    msg = one_line_error(lambda: render_video(joints, missing, size=(64, 48), progress=False))
    assert str(missing) in msg and "cannot write" in msg
    msg = one_line_error(lambda: render_video(joints, tmp_path, size=(64, 48), progress=False))
    assert str(tmp_path) in msg
    msg = one_line_error(lambda: render_video(joints, tmp_path / "out.gif", size=(64, 48), progress=False))
    assert ".mp4" in msg


def test_missing_audio_gives_one_line(tmp_path):
    song = tmp_path / "missing.wav"
    out = tmp_path / "out.mp4"
    msg = one_line_error(lambda: render_video(travelling_dance(4, 0.0), out, audio_path=song,
                                              size=(64, 48), progress=False))
    assert str(song) in msg and "not found" in msg
    assert not out.exists() and not partial_path(out).exists()


def test_bad_sizes_and_joints_give_one_line(tmp_path):
    out = tmp_path / "out.mp4"
    joints = travelling_dance(4, 0.0)
    msg = one_line_error(lambda: render_video(joints, out, size=(321, 240), progress=False))
    assert "even" in msg and "322x240" in msg
    assert "out of range" in one_line_error(lambda: render_video(joints, out, size=(8, 8), progress=False))
    assert "preset" in one_line_error(lambda: render_video(joints, out, preset="quick", progress=False))
    assert "expected" in one_line_error(lambda: render_video(joints[:, :23], out, progress=False))
    nan = joints.copy()
    nan[2, 5, 1] = np.nan
    assert "NaN" in one_line_error(lambda: render_video(nan, out, progress=False))
    assert "not found" in one_line_error(lambda: probe_video(tmp_path / "none.mp4"))
    assert not out.exists() and not partial_path(out).exists()


@pytest.mark.gl
def test_failing_render_leaves_no_file(tmp_path):
    out = tmp_path / "broken.mp4"

    def hud(frame: int) -> HudState:
        if frame == 20:
            raise RuntimeError("engine died at frame 20")
        return HudState(bpm=100.0)

    with pytest.raises(RuntimeError, match="frame 20"):
        render_video(travelling_dance(60, 0.0), out, size=(160, 120), hud=hud, progress=False)
    assert not out.exists() and not partial_path(out).exists()
    assert list(tmp_path.iterdir()) == []


@pytest.mark.gl
def test_bench_export_reports_its_numbers(capsys):
    from app.video import bench_export

    res = bench_export(seconds=0.25, size=(160, 120), dancers=2)
    assert res["frames"] == 15 and res["s_per_s"] > 0 and res["render_cpu_ms"] > 0
    assert res["encode_cpu_ms"] > 0
    out = capsys.readouterr().out
    assert "160x120" in out and "2 dancers" in out
