"""`midget render` checks: a real H.264 file with the song, read back with the bundled ffmpeg,
the motion written beside it, and the BVH imported by an independent tool (Blender).

The song is synthetic (a click track) and the model the tiny random bundle: the video's
layout (duration, frame count, size, audio stream) and the exported motion's equality
with `generate` hold for any weights.
"""

from __future__ import annotations

import re
import shutil
import subprocess

import numpy as np
import pytest
import soundfile as sf
import torch

from app.cli import main
from app.video import probe_video
from conftest import tiny_bundle
from midget.audio.signals import click_track
from midget.bundle import save_bundle
from midget.data.bvh import joints_to_bvh, read_bvh, smpl_joints
from midget.generate import generate
from midget.options import GenerationOptions

SR = 44100
SECONDS = 5.0

pytestmark = pytest.mark.gl


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)   # faster on a busy 2-core machine; same results
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    d = tmp_path_factory.mktemp("render")
    bundle = tiny_bundle()
    save_bundle(bundle, d / "bundle")
    audio = click_track(120, SECONDS, SR)[0]
    sf.write(d / "song.wav", audio, SR, subtype="PCM_16")
    audio = sf.read(d / "song.wav", dtype="float32")[0]      # what generate will read back
    return d, bundle, audio


def test_render_five_second_song(setup, capsys):
    d, bundle, audio = setup
    out = d / "out.mp4"
    args = ["render", str(d / "song.wav"), "-o", str(out), "--bundle", str(d / "bundle"),
            "--size", "320x240", "--seed", "4", "--bvh", str(d / "out.bvh"), "--npz", str(d / "out.npz")]
    assert main(args) == 0
    info = probe_video(out)
    assert info["frames"] == 300 and info["fps"] == 60.0
    assert info["duration"] == pytest.approx(SECONDS, abs=0.05)
    assert (info["width"], info["height"]) == (320, 240) and info["video_codec"] == "h264"
    assert info["has_audio"] and info["audio_codec"] == "aac"
    offline = generate(bundle, audio, SR, options=GenerationOptions(seed=4))
    with np.load(d / "out.npz") as z:
        assert np.array_equal(z["joints"], offline.joints) and float(z["fps"]) == 60.0
        assert np.array_equal(z["codes_up"], offline.codes_up)
    got = smpl_joints(read_bvh(d / "out.bvh"))
    np.testing.assert_allclose(got, smpl_joints(joints_to_bvh(offline.joints)), atol=1e-5)
    assert "s of work per second of video" in capsys.readouterr().out


def test_render_at_another_frame_rate_with_two_dancers(setup):
    d, _, _ = setup
    out = d / "two.mkv"
    assert main(["render", str(d / "song.wav"), "-o", str(out), "--bundle", str(d / "bundle"),
                 "--size", "96x64", "--fps", "30", "--dancers", "2", "--bvh", str(d / "two.bvh")]) == 0
    info = probe_video(out)
    assert info["frames"] == 150 and info["fps"] == 30.0 and info["has_audio"]
    assert info["duration"] == pytest.approx(SECONDS, abs=0.05)
    assert read_bvh(d / "two_0.bvh").frames == 300 and read_bvh(d / "two_1.bvh").frames == 300


@pytest.mark.parametrize("extra, message", [
    (["--size", "321x240"], "odd"),
    (["--bvh", "x.npz"], "expected a file name ending in .bvh"),
    (["--npz", "/no/such/dir/x.npz"], "output directory does not exist"),
    (["--fps", "0"], "--fps must be in"),
])
def test_bad_options_fail_in_one_line(setup, capsys, extra, message):
    d, _, _ = setup
    args = ["render", str(d / "song.wav"), "-o", str(d / "bad.mp4"), "--bundle", str(d / "bundle"), *extra]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1 and err.startswith("midget: error:")


BLENDER_SCRIPT = """
import builtins, sys
import bpy
import io_anim_bvh.import_bvh as ib
# Debian's Blender 3.4 importer opens files with mode 'rU', which Python 3.11 removed
ib.open = lambda path, mode="r", *a, **k: builtins.open(path, mode.replace("U", ""), *a, **k)
bpy.ops.import_anim.bvh(filepath=sys.argv[-1], update_scene_fps=True, update_scene_duration=True)
ob, sc = bpy.context.object, bpy.context.scene
lo, hi = ob.animation_data.action.frame_range
print("BVHCHECK", len(ob.data.bones), int(lo), int(hi), sc.render.fps / sc.render.fps_base)
sc.frame_set(100)
print("BVHPOSE", *(ob.matrix_world @ ob.pose.bones["left_wrist"].head))
"""


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("blender") is None, reason="Blender not installed (apt-get install blender)")
def test_blender_imports_the_exported_bvh(setup, tmp_path):
    d, bundle, audio = setup
    bvh = tmp_path / "dance.bvh"
    assert main(["generate", str(d / "song.wav"), "-o", str(bvh), "--bundle", str(d / "bundle")]) == 0
    script = tmp_path / "check.py"
    script.write_text(BLENDER_SCRIPT)
    res = subprocess.run(["blender", "-b", "--factory-startup", "--python", str(script), "--", str(bvh)],
                         capture_output=True, text=True, timeout=120)
    check = re.search(r"^BVHCHECK (\d+) (\d+) (\d+) ([\d.]+)$", res.stdout, re.M)
    assert check, res.stdout[-2000:] + res.stderr[-2000:]
    assert check.groups() == ("24", "1", "300", "60.0")       # 24 bones, frames 1..300, 60 fps
    pose = re.search(r"^BVHPOSE (\S+) (\S+) (\S+)$", res.stdout, re.M)
    wrist = smpl_joints(read_bvh(bvh))[99, 20]                 # Blender frame 100 = our frame 99
    # Blender is z-up: our y-up (x, y, z) is its (x, -z, y)
    np.testing.assert_allclose([float(v) for v in pose.groups()], [wrist[0], -wrist[2], wrist[1]], atol=1e-4)
