"""Real avatars: reading them (midget/avatar.py), their bad files' one-line errors, and drawing
them (app/avatar.py's AvatarDrawer through the renderer, headless EGL and a window under Xvfb).

The drawing checks look at pixels the test locates itself: the avatar's own mesh skinned here on
the CPU (midget.avatar.skin_vertices) and projected with the camera's matrices must land on
avatar pixels (the GPU skinned it the same way), its face shows from the front and not from
behind, its raised left arm is on its left, its soles touch the floor, its texture shows.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from app.cli import main
from conftest import DATA
from midget import humanoid as hu
from midget import skeleton as sk
from midget.avatar import NAMINGS, _glb_chunks, load_avatar, lowest_foot, skin_matrices, skin_vertices
from midget.errors import MidgetError
from midget.gltf import _write

GODETTE, MANNEQUINY = DATA / "avatars" / "godette.vrm", DATA / "avatars" / "mannequiny.glb"
W, H = 320, 240
KEY_GREEN = (0.0, 0.8, 0.0)


# ----------------------------------------------------------------------------- reading

def test_godette_reads_as_a_vrm_turned_to_face_plus_z():
    a = load_avatar(GODETTE)
    lay = a.rest.layout
    assert a.naming == "VRM 0.x" and "upperChest" not in lay.bones and len(lay.bones) == 21
    assert a.triangles == 3439 and len(a.materials) == 5 and a.materials[0].texture.shape == (1024, 1024, 4)
    assert a.credit == '"Low-Poly Godette" by SirRichard94 (CC_BY)'
    np.testing.assert_allclose(a.facing, np.diag([-1.0, 1.0, -1.0]), atol=1e-7)   # VRM 0.x faces -z
    # the file's left upper leg lies at x = -0.11 (its left at -x): here at +x, like SMPL's left
    assert a.rest.position("leftUpperLeg")[0] == pytest.approx(0.11, abs=1e-4)
    assert a.rest.position("leftToes")[2] > a.rest.position("leftFoot")[2]      # toes forward (+z)
    assert a.rest.floor == pytest.approx(0.0, abs=1e-6) and a.height == pytest.approx(1.495, abs=1e-3)
    assert set(a.rest.hand_tips) == {"leftHand", "rightHand"}


def test_mannequiny_binds_from_its_inverse_bind_matrices_not_its_posed_nodes():
    a = load_avatar(MANNEQUINY)
    assert a.naming.startswith("built-in unreal") and len(a.rest.layout.bones) == 21
    np.testing.assert_allclose(a.facing, np.eye(3), atol=1e-12)
    # bind pose: standing, feet at the floor, the hips 0.95 m up (its stored nodes: feet 0.5 m up)
    assert a.rest.position("hips")[1] == pytest.approx(0.9477, abs=1e-3)
    assert a.rest.position("leftFoot")[1] == pytest.approx(0.1098, abs=1e-3)
    assert abs(a.rest.floor) < 0.01 and a.height == pytest.approx(1.798, abs=0.01)
    # every vertex's weights sum to one, in at most four slots
    for p in a.primitives:
        np.testing.assert_allclose(p.weights.sum(1), 1.0, atol=1e-5)
        assert p.slots.max() < a.slots


@pytest.mark.parametrize("path", [GODETTE, MANNEQUINY])
def test_the_bind_pose_skins_to_itself_and_a_turn_turns_the_mesh(path):
    a = load_avatar(path)
    b = len(a.rest.layout.bones)
    eye = np.broadcast_to(np.eye(3), (b, 3, 3))
    m = skin_matrices(a, eye, a.rest.positions)
    for p in a.primitives:
        np.testing.assert_allclose(skin_vertices(p, m), p.positions, atol=1e-6)
    turn = sk.axis_angle_to_matrix_np(np.array([0.0, np.pi / 2, 0.0]))          # the whole body a quarter turn
    hips = a.rest.position("hips")
    m = skin_matrices(a, np.broadcast_to(turn, (b, 3, 3)), hips + (a.rest.positions - hips) @ turn.T)
    p = a.primitives[0]
    np.testing.assert_allclose(skin_vertices(p, m), hips + (p.positions - hips) @ turn.T, atol=1e-5)


@pytest.mark.parametrize("path", [GODETTE, MANNEQUINY])
def test_standing_in_smpls_rest_its_soles_touch_the_floor(path):
    a = load_avatar(path)
    rest = sk.rest_pose() - [0.0, sk.rest_pose()[:, 1].min(), 0.0]
    w, x = hu.pose_avatar(rest, np.broadcast_to(np.eye(3), (24, 3, 3)), a.rest)
    assert abs(lowest_foot(a, w, x)) < 1e-6
    assert a.rest.scale == pytest.approx(a.rest.leg_length / hu.SMPL_LEG)
    assert 0.6 < load_avatar(GODETTE).rest.scale < 0.75 and 0.95 < load_avatar(MANNEQUINY).rest.scale < 1.05


# ----------------------------------------------------------------------------- bad files

def rewritten(tmp_path, change, name="plain.glb"):
    """Mannequiny with its JSON changed by `change(doc)`, as a new .glb."""
    doc, blob = _glb_chunks(MANNEQUINY.read_bytes(), MANNEQUINY)
    change(doc)
    out = tmp_path / name
    _write(out, doc, blob)
    return out


def renamed(doc):
    for n in doc["nodes"]:
        n["name"] = "bone_" + n["name"]


def test_bad_files_are_one_line_errors(tmp_path):
    text = tmp_path / "notes.glb"
    text.write_text("hello")
    with pytest.raises(MidgetError, match=r"notes.glb: not a glTF file"):
        load_avatar(text)
    with pytest.raises(MidgetError, match="no such file"):
        load_avatar(tmp_path / "none.vrm")
    with pytest.raises(MidgetError, match="not an avatar file"):
        load_avatar(DATA / "sample_smpl_motion.pkl")
    bare = tmp_path / "bare.gltf"
    bare.write_text(json.dumps({"asset": {"version": "2.0"}, "nodes": [{"name": "a"}]}))
    with pytest.raises(MidgetError, match="bare.gltf: no skinned mesh"):
        load_avatar(bare)
    plain = rewritten(tmp_path, renamed)
    with pytest.raises(MidgetError, match=r"plain.glb: no humanoid bone map .* --bone-map"):
        load_avatar(plain)


def test_a_bone_map_maps_a_plain_gltf_and_names_what_is_missing(tmp_path):
    plain = rewritten(tmp_path, renamed)
    table = {b: "bone_" + n for b, n in NAMINGS["unreal (thigh.l)"].items() if b != "upperChest"}
    good = tmp_path / "map.json"
    good.write_text(json.dumps(table))
    a = load_avatar(plain, good)
    np.testing.assert_allclose(a.rest.positions, load_avatar(MANNEQUINY).rest.positions, atol=1e-12)
    assert a.naming == "bone map map.json"
    short = tmp_path / "short.json"
    short.write_text(json.dumps({b: n for b, n in table.items() if b not in ("leftFoot", "rightHand")}))
    with pytest.raises(MidgetError, match="missing humanoid bones rightHand, leftFoot"):
        load_avatar(plain, short)
    wrong = tmp_path / "wrong.json"
    wrong.write_text(json.dumps({**table, "head": "no_such_node"}))
    with pytest.raises(MidgetError, match="wrong.json: no node named 'no_such_node'"):
        load_avatar(plain, wrong)
    swapped = tmp_path / "swapped.json"
    swap = {b.replace("left", "@").replace("right", "left").replace("@", "right"): n for b, n in table.items()}
    swapped.write_text(json.dumps(swap))
    with pytest.raises(MidgetError, match="left and right bones look swapped"):
        load_avatar(plain, swapped)
    broken = tmp_path / "broken.json"
    broken.write_text("{")
    with pytest.raises(MidgetError, match="broken.json: not a readable JSON bone map"):
        load_avatar(plain, broken)


def test_the_command_line_says_it_in_one_line(tmp_path, capsys):
    text = tmp_path / "notes.vrm"
    text.write_text("hello")
    song = tmp_path / "dance.npz"
    np.savez(song, joints=np.tile(sk.rest_pose(), (4, 1, 1)).astype("f4"), fps=60.0)
    for args, message in ((["render", str(song), "-o", str(tmp_path / "o.mp4"), "--avatar", str(text)],
                           "notes.vrm: not a glTF file"),
                          (["render", str(song), "-o", str(tmp_path / "o.mp4"), "--bone-map", "x.json"],
                           "--bone-map is for --avatar FILE"),
                          (["generate", str(song), "-o", str(tmp_path / "o.bvh"), "--avatar", str(GODETTE)],
                           "--avatar is for a .glb output")):
        assert main(args) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("midget: error:") and message in err and len(err.splitlines()) == 1, err


# ----------------------------------------------------------------------------- drawing

def arm_up_pose():
    """SMPL's rest with the left upper arm raised 60 degrees (its left: +x) and the body on the floor."""
    rot = np.tile(np.eye(3), (24, 1, 1))
    rot[16] = sk.axis_angle_to_matrix_np(np.array([0.0, 0.0, np.radians(60)]))
    joints = sk.fk_np(rot[None])[0]
    return joints - [0.0, joints[:, 1].min(), 0.0], rot


def render(avatar, poses, rotations, camera=None, offsets=None):
    from app.renderer import Camera, Palette, Renderer

    look = Palette(floor_y=0.0, background=KEY_GREEN, floor=KEY_GREEN, grid_cell=0.0, shadow=0.0)
    with Renderer.headless(W, H, palette=look, avatar=avatar) as r:     # a key-green world: only the avatar shows
        r.camera = camera or Camera()
        placed = r.draw(poses, rotations=rotations, offsets=offsets)
        return r.read_rgb().astype(int), r.camera, placed


def posed_vertices(avatar, joints, rot, origin=(0.0, 0.0, 0.0)):
    w, x = hu.pose_avatar(joints, rot, avatar.rest, origin)
    m = skin_matrices(avatar, w, x)
    return np.concatenate([skin_vertices(p, m)[np.unique(p.indices)] for p in avatar.primitives]), x  # drawn ones


def is_background(px):
    return (np.abs(px - np.round(np.array(KEY_GREEN) * 255)).max(-1) <= 2)


def on_avatar(img, px):
    """(V,) whether pixel px (V, 2) or one of its 8 neighbours shows the avatar (a vertex on the
    silhouette's edge may fall a fraction of a pixel outside the rasterised triangles)."""
    hit = np.zeros(len(px), bool)
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            q = np.clip(px + [dx, dy], 0, [img.shape[1] - 1, img.shape[0] - 1])
            hit |= ~is_background(img[q[:, 1], q[:, 0]])
    return hit


@pytest.mark.gl
@pytest.mark.parametrize("path", [GODETTE, MANNEQUINY])
def test_the_gpu_skins_the_avatar_where_the_cpu_does(path):
    """Every vertex skinned on the CPU projects onto an avatar pixel (not the key green); the
    raised left arm lies right of the body in the image (the camera faces the dancer)."""
    a = load_avatar(path)
    joints, rot = arm_up_pose()
    img, cam, _ = render(a, [joints], [rot])
    verts, x = posed_vertices(a, joints, rot)
    px = np.floor(cam.project(verts, W, H)).astype(int)
    inside = (px[:, 0] >= 0) & (px[:, 0] < W) & (px[:, 1] >= 0) & (px[:, 1] < H)
    assert inside.mean() > 0.99
    assert on_avatar(img, px[inside]).mean() > 0.995     # (2 of Godette's 3000 sit a pixel off her silhouette)
    hand = cam.project(x[a.rest.layout.index("leftHand")], W, H)
    head = cam.project(x[a.rest.layout.index("head")], W, H)
    assert hand[0] > head[0] + 20 and hand[1] < cam.project(x[a.rest.layout.index("leftUpperArm")], W, H)[1]
    # where no vertex comes near: the background
    near = np.zeros((H, W), bool)
    for dx in range(-4, 5):
        for dy in range(-4, 5):
            q = np.clip(px[inside] + [dx, dy], 0, [W - 1, H - 1])
            near[q[:, 1], q[:, 0]] = True
    assert is_background(img[~near]).all()


def skin_tone(px):
    """Godette's face texture: light pink pixels (about 254, 212, 212; her hair is blue)."""
    r, g, b = px[..., 0], px[..., 1], px[..., 2]
    return (r > 230) & (r > g + 20) & (np.abs(g - b) < 20) & (b > 150)


@pytest.mark.gl
def test_godette_shows_her_textured_face_from_the_front_and_hair_from_behind():
    from app.renderer import Camera

    a = load_avatar(GODETTE)
    rest = sk.rest_pose() - [0.0, sk.rest_pose()[:, 1].min(), 0.0]
    eye = np.tile(np.eye(3), (24, 1, 1))
    counts = []
    for yaw in (0.0, 180.0):
        cam = Camera(yaw=yaw, pitch=5.0, distance=1.6, target=(0.0, 0.9, 0.0))
        img, cam, _ = render(a, [rest], [eye], camera=cam)
        _, x = posed_vertices(a, rest, eye)
        cx, cy = cam.project(x[a.rest.layout.index("head")] + [0.0, 0.15, 0.0], W, H).astype(int)
        box = img[max(cy - 40, 0):cy + 40, max(cx - 40, 0):cx + 40]
        counts.append(int(skin_tone(box).sum()))
        if yaw == 0.0:
            assert len(np.unique(box.reshape(-1, 3), axis=0)) > 50        # a texture, not a flat colour
    front, back = counts
    assert front > 300 and back < front / 10, counts


@pytest.mark.gl
def test_two_avatars_stand_side_by_side_on_the_floor():
    a = load_avatar(MANNEQUINY)
    joints, rot = arm_up_pose()
    img, cam, placed = render(a, [joints, joints], [rot, rot], offsets=[-0.7, 0.7])
    for off in (-0.7, 0.7):
        verts, _ = posed_vertices(a, joints + [off, 0.0, 0.0], rot, origin=(off, 0.0, 0.0))
        assert abs(verts[:, 1].min()) < 0.006                       # soles on the floor (y = 0)
        px = np.floor(cam.project(verts, W, H)).astype(int)
        assert on_avatar(img, px).mean() > 0.995
        assert np.sign(px[:, 0].mean() - W / 2) == np.sign(off)


@pytest.mark.gl
def test_a_window_process_draws_the_avatar(xvfb_display, monkeypatch, tmp_path):
    from app.window import WindowProcess

    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setenv("DISPLAY", xvfb_display)
    joints, rot = arm_up_pose()
    with WindowProcess(160, 120, fps=30.0, avatar=GODETTE) as win:
        for _ in range(3):
            assert win.frame([joints], rotations=[rot])
        assert win.frame([joints])                                    # no rotations: IK
    bad = tmp_path / "bad.vrm"
    bad.write_text("hello")
    with pytest.raises(MidgetError, match="bad.vrm: not a glTF file"):
        WindowProcess(160, 120, avatar=bad)


@pytest.mark.gl
def test_render_draws_a_motion_made_earlier_on_the_avatar(tmp_path, capsys):
    """`midget render MOTION --audio SONG --avatar FILE`: a dance made earlier, its song muxed in;
    a recording's directory brings its own audio."""
    import soundfile as sf

    from app.video import probe_video
    from midget.audio.signals import click_track

    joints, rot = arm_up_pose()
    sway = np.linspace(0.0, 0.3, 90)[:, None, None] * [1.0, 0.0, 0.0]
    motion = tmp_path / "dance.npz"
    np.savez(motion, joints=(joints + sway).astype("f4"), fps=60.0, rotations=np.tile(rot, (90, 1, 1, 1)).astype("f4"))
    song = tmp_path / "song.wav"
    sf.write(song, click_track(120, 3.0, 44100)[0], 44100, subtype="PCM_16")
    out = tmp_path / "out.mp4"
    assert main(["render", str(motion), "--audio", str(song), "-o", str(out), "--size", "160x120",
                 "--avatar", str(MANNEQUINY)]) == 0
    info = probe_video(out)
    assert info["frames"] == 90 and info["has_audio"] and (info["width"], info["height"]) == (160, 120)
    assert "motion dance.npz on mannequiny.glb" in capsys.readouterr().out
    rec = tmp_path / "session"
    rec.mkdir()
    (rec / "session.npz").write_bytes(motion.read_bytes())
    (rec / "audio.wav").write_bytes(song.read_bytes())
    assert main(["render", str(rec), "-o", str(tmp_path / "rec.mp4"), "--size", "160x120", "--fps", "30",
                 "--avatar", str(GODETTE)]) == 0
    info = probe_video(tmp_path / "rec.mp4")
    assert info["frames"] == 45 and info["has_audio"]
    assert main(["render", str(song), "--audio", str(song), "-o", str(tmp_path / "bad.mp4")]) == 2
    assert "--audio is for a motion input" in capsys.readouterr().err
