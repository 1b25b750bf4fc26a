"""glTF dances (midget/gltf.py): read back the way a glTF player plays them, and by Blender.

A .glb is evaluated here as any loader does it (each node's animated or stored TRS, world =
parent world then local; a skinned vertex moves by joint world x inverse bind matrix), with no
code of the writer: on SMPL's skeleton its joints are the dance's joints at every key, on an
avatar its skinned mesh is the avatar posed by the retarget. Debian's Blender (skipped where it
is absent, as the BVH check is) imports the SMPL one frame-exact.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess

import numpy as np
import pytest
import soundfile as sf
import torch

from app.cli import main
from conftest import DATA, tiny_bundle
from midget import humanoid as hu
from midget import skeleton as sk
from midget.audio.signals import click_track
from midget.avatar import load_avatar, skin_matrices, skin_vertices
from midget.bundle import save_bundle
from midget.errors import MidgetError
from midget.export import load_motion, save_motion
from midget.gltf import accessor, node_worlds, read_glb
from midget.motion import Motion

GODETTE, MANNEQUINY = DATA / "avatars" / "godette.vrm", DATA / "avatars" / "mannequiny.glb"
SR, SECONDS = 44100, 5.0


@pytest.fixture(scope="module")
def dance():
    """The first 4 s of a dance of the shipped (rigged) model: joints and its own rotations."""
    from midget.bundle import load_bundle
    from midget.data.synthetic import render_song
    from midget.generate import generate
    from midget.options import GenerationOptions

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        audio, sr = render_song("house", 4.0, seed=1)
        m = generate(load_bundle("default"), audio, sr, options=GenerationOptions(seed=2))
    finally:
        torch.set_num_threads(n)
    return m


def keys(doc, blob):
    anim = doc["animations"][0]
    return accessor(doc, blob, anim["samplers"][0]["input"])[:, 0]


def test_the_smpl_glb_plays_the_dance_joints_at_60_fps(dance, tmp_path):
    path = save_motion(tmp_path / "dance.glb", dance)
    doc, blob = read_glb(path)
    times = keys(doc, blob)
    assert len(times) == dance.frames == 240
    np.testing.assert_allclose(times, np.arange(240) / 60.0, atol=1e-6)          # a key a frame, 4 s
    names = [n.get("name") for n in doc["nodes"]]
    idx = [names.index(j) for j in sk.JOINT_NAMES]
    worst = 0.0
    for k in range(0, 240, 7):
        worst = max(worst, np.abs(node_worlds(doc, blob, k)[idx, :3, 3] - dance.joints[k]).max())
    assert worst < 1e-5                                                          # float32 keys
    # its rest: the exact T-pose (the elbow out along +x, the knee straight down), SMPL's bone lengths
    elbow, knee = doc["nodes"][idx[18]]["translation"], doc["nodes"][idx[4]]["translation"]
    np.testing.assert_allclose(sk.unit_np(np.array(elbow)), [1, 0, 0], atol=1e-6)
    np.testing.assert_allclose(sk.unit_np(np.array(knee)), [0, -1, 0], atol=1e-6)
    # something to see: a stick figure skinned to the 24 joints
    skin = doc["skins"][0]
    assert [names[j] for j in skin["joints"]] == list(sk.JOINT_NAMES) and len(doc["meshes"]) == 1
    back = load_motion(path)                                                     # and read back
    assert back.fps == 60.0
    np.testing.assert_allclose(back.joints, dance.joints, atol=1e-5)
    np.testing.assert_allclose(back.rotations, dance.rotations, atol=1e-5)


def test_a_joints_only_motion_goes_through_ik(tmp_path, dance):
    joints = dance.joints[:30]
    path = save_motion(tmp_path / "ik.glb", Motion(joints))
    np.testing.assert_allclose(load_motion(path).joints, joints, atol=1e-5)


@pytest.mark.parametrize("path", [GODETTE, MANNEQUINY])
def test_the_avatar_glb_skins_as_the_retarget_poses_it(dance, tmp_path, path):
    """Played by the glTF rules, the avatar's mesh at key k is the avatar as the retarget (the
    preview, VMC) poses it at frame k, to float32 precision; its own file comes along."""
    av = load_avatar(path)
    out = save_motion(tmp_path / f"on_{path.stem}.glb", dance, avatar=av)
    doc, blob = read_glb(out)
    assert len(keys(doc, blob)) == dance.frames and len(doc["animations"]) == 1
    if path.suffix == ".vrm":
        assert "VRM" in doc["extensions"] and doc["extensions"]["VRM"]["meta"]["author"] == "SirRichard94"
    skin = doc["skins"][0]
    ibm = accessor(doc, blob, skin["inverseBindMatrices"]).reshape(-1, 4, 4).transpose(0, 2, 1)
    mesh_node = next(i for i, n in enumerate(doc["nodes"]) if n.get("skin") == 0)
    prim = doc["meshes"][doc["nodes"][mesh_node]["mesh"]]["primitives"][-1]
    pos = accessor(doc, blob, prim["attributes"]["POSITION"]).astype(np.float64)
    jnt = accessor(doc, blob, prim["attributes"]["JOINTS_0"]).astype(np.int64)
    wgt = accessor(doc, blob, prim["attributes"]["WEIGHTS_0"]).astype(np.float64)
    ours = next(p for p in av.primitives if len(p.positions) == len(pos))
    a, x = hu.pose_avatar(dance.joints.astype(np.float64), dance.rotations.astype(np.float64), av.rest)
    worst = 0.0
    for k in (0, 101, 239):
        world = node_worlds(doc, blob, k)
        mats = world[skin["joints"]] @ ibm                                        # (J, 4, 4)
        m = (wgt[..., None, None] * mats[jnt]).sum(1)
        played = (m[:, :3, :3] @ pos[..., None])[..., 0] + m[:, :3, 3]           # the file's frame
        want = skin_vertices(ours, skin_matrices(av, a[k], x[k])) @ av.facing       # SMPL's frame -> the file's
        worst = max(worst, np.abs(played - want).max())
    print(f"{path.name}: played mesh against the retarget, worst {worst * 1000:.4f} mm")
    assert worst < 2e-5, worst
    with pytest.raises(MidgetError, match="not a dance on SMPL's skeleton"):
        load_motion(out)


def test_export_options_are_checked(tmp_path, dance):
    with pytest.raises(MidgetError, match="a dance on an avatar's skeleton is written as .glb"):
        save_motion(tmp_path / "x.bvh", dance, avatar=load_avatar(MANNEQUINY))
    with pytest.raises(MidgetError, match="T-pose rest is a BVH option"):
        save_motion(tmp_path / "x.glb", dance, tpose=True)
    with pytest.raises(MidgetError, match="one dancer per .glb"):
        save_motion(tmp_path / "two.glb", Motion(np.stack([dance.joints, dance.joints])))


# ----------------------------------------------------------------------------- the command line

@pytest.fixture(scope="module")
def song(tmp_path_factory):
    d = tmp_path_factory.mktemp("glb")
    save_bundle(tiny_bundle(), d / "bundle")
    sf.write(d / "song.wav", click_track(120, SECONDS, SR)[0], SR, subtype="PCM_16")
    return d


def test_generate_writes_a_glb_as_long_as_the_song(song, tmp_path, capsys):
    out = tmp_path / "dance.glb"
    assert main(["generate", str(song / "song.wav"), "-o", str(out), "--bundle", str(song / "bundle")]) == 0
    doc, blob = read_glb(out)
    times = keys(doc, blob)
    assert len(times) == 300 and times[-1] == pytest.approx((300 - 1) / 60)     # 5 s at 60 fps
    on = tmp_path / "on_godette.glb"
    assert main(["generate", str(song / "song.wav"), "-o", str(on), "--bundle", str(song / "bundle"),
                 "--avatar", str(GODETTE)]) == 0
    assert "on godette.vrm's skeleton" in capsys.readouterr().out
    doc, _ = read_glb(on)
    assert "VRM" in doc["extensions"] and len(doc["nodes"]) == 71


def test_a_recording_converts_to_a_glb_and_a_tpose_bvh(tmp_path, dance):
    rec = tmp_path / "session"
    rec.mkdir()
    np.savez(rec / "session.npz", joints=dance.joints, fps=60.0, rotations=dance.rotations)
    (rec / "manifest.json").write_text(json.dumps({"format": "midget-session-1"}))
    assert main(["convert", str(rec), str(tmp_path / "rec.glb")]) == 0
    np.testing.assert_allclose(load_motion(tmp_path / "rec.glb").joints, dance.joints, atol=1e-5)
    assert main(["convert", str(rec), str(tmp_path / "rec.bvh"), "--tpose"]) == 0
    np.testing.assert_allclose(load_motion(tmp_path / "rec.bvh").joints, dance.joints, atol=1e-5)
    text = (tmp_path / "rec.bvh").read_text()
    elbow = re.search(r"JOINT left_elbow\s*\{\s*OFFSET (\S+) (\S+) (\S+)", text).groups()
    np.testing.assert_allclose(sk.unit_np(np.array([float(v) for v in elbow])), [1, 0, 0], atol=1e-9)
    (rec / "session.npz").unlink()
    with pytest.raises(MidgetError, match="no session.npz; rebuild it with `midget recover"):
        load_motion(rec)


BLENDER_SCRIPT = """
import sys
try:
    import numpy
except ImportError:
    print("GLB_NO_NUMPY")
    raise SystemExit(0)
if not hasattr(numpy, "bool"):
    numpy.bool = bool   # Debian's Blender 3.4 glTF importer uses np.bool, which numpy 1.24 removed
import bpy
bpy.ops.wm.read_factory_settings(use_empty=True)
sc = bpy.context.scene
sc.render.fps = 60
bpy.ops.import_scene.gltf(filepath=sys.argv[-2])
arm = next(o for o in bpy.data.objects if o.type == "ARMATURE")
lo, hi = arm.animation_data.action.frame_range
print("GLBCHECK", len(arm.data.bones), int(lo), int(hi), sum(o.type == "MESH" for o in bpy.data.objects))
for f in map(int, sys.argv[-1].split(",")):
    sc.frame_set(f)
    for b in arm.pose.bones:
        print("GLBPOSE", f, b.name, *(arm.matrix_world @ b.head))
"""


def blender(script_args, tmp_path):
    script = tmp_path / "check.py"
    script.write_text(BLENDER_SCRIPT)
    res = subprocess.run(["blender", "-b", "--factory-startup", "--python", str(script), "--", *script_args],
                         capture_output=True, text=True, timeout=300)
    if "GLB_NO_NUMPY" in res.stdout:
        pytest.skip("Blender's Python has no numpy, which its glTF importer needs (apt-get install python3-numpy)")
    check = re.search(r"^GLBCHECK (\d+) (\d+) (\d+) (\d+)$", res.stdout, re.M)
    assert check, res.stdout[-2000:] + res.stderr[-2000:]
    poses = {}
    for f, name, *xyz in re.findall(r"^GLBPOSE (\d+) (\S+) (\S+) (\S+) (\S+)$", res.stdout, re.M):
        poses[(int(f), name)] = np.array([float(v) for v in xyz])
    return tuple(int(v) for v in check.groups()), poses


def blender_to_ours(p: np.ndarray) -> np.ndarray:
    """Blender is z-up: its (x, y, z) is our y-up (x, z, -y)."""
    return np.array([p[0], p[2], -p[1]])


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("blender") is None, reason="Blender not installed (apt-get install blender)")
def test_blender_imports_the_smpl_glb_frame_exact(dance, tmp_path):
    path = save_motion(tmp_path / "dance.glb", dance)
    frames = (0, 1, 60, 150, 239)
    (bones, lo, hi, meshes), poses = blender([str(path), ",".join(map(str, frames))], tmp_path)
    assert (bones, lo, hi, meshes) == (24, 0, 239, 1)              # 24 joints, keys 0..239 at 60 fps
    worst = max(np.abs(blender_to_ours(poses[(f, name)]) - dance.joints[f, j]).max()
                for f in frames for j, name in enumerate(sk.JOINT_NAMES))
    print(f"Blender against the dance: worst joint {worst * 1000:.4f} mm over {len(frames)} frames")
    assert worst < 1e-3                                            # within a millimetre, frame for frame


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("blender") is None, reason="Blender not installed (apt-get install blender)")
def test_blender_plays_the_dance_on_the_avatar(dance, tmp_path):
    av = load_avatar(MANNEQUINY)
    path = save_motion(tmp_path / "on_mannequiny.glb", dance, avatar=av)
    (bones, lo, hi, meshes), poses = blender([str(path), "0,120"], tmp_path)
    assert (bones, lo, hi) == (45, 0, 239) and meshes == 1
    a, x = hu.pose_avatar(dance.joints.astype(np.float64), dance.rotations.astype(np.float64), av.rest)
    for f in (0, 120):
        for bone in ("leftHand", "rightFoot", "head", "hips"):
            got = blender_to_ours(poses[(f, node_name(path, av.bone_nodes[bone]))])
            np.testing.assert_allclose(av.facing @ got, x[f, av.rest.layout.index(bone)], atol=1e-4)


def node_name(path, node: int) -> str:
    doc, _ = read_glb(path)
    return doc["nodes"][node]["name"]
