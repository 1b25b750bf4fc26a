"""The humanoid T-pose retarget (midget/humanoid.py), checked through VMC on two real avatars.

A receiver is played here the way EVMC4U applies VMC (each received local rotation onto that
avatar's humanoid bone from its bind pose, world = parent world then local; the hips position
scaled to the avatar's leg length where the sender does not scale it), in Unity's frame, on
avatars read straight from their files: Godette (VRM 0.x, faces -z in the file: UniVRM
reverses z) and Mannequiny (glTF facing +z: reversed in x, as UniVRM does VRM 1.0). The
posed avatar's bone aims are compared with the dancer's over whole generated dances, and its
skinned mesh's lowest foot point with the floor.

Figures (printed with -s): per bone median and worst angle, before (rest "smpl") and after
(rest = the avatar); the floor where the dancer's foot is planted and over all frames.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest
import torch

from app import vmc
from conftest import DATA, osc_receiver
from midget import humanoid as hu
from midget import skeleton as sk
from midget.avatar import load_avatar, lowest_foot
from midget.errors import MidgetError

GODETTE, MANNEQUINY = DATA / "avatars" / "godette.vrm", DATA / "avatars" / "mannequiny.glb"
AVATARS = {"godette": GODETTE, "mannequiny": MANNEQUINY}
ANGLE_TOL = 2.0          # degrees: every bone along the dancer's
FLOOR_TOL = 0.02         # metres: a planted foot's lowest point on the floor, never deeper below it


# ----------------------------------------------------------------------------- pure retarget

def exact_tpose():
    """SMPL local rotations that put SMPL's skeleton in the exact T-pose: R_j = C_p C_j^T."""
    c = hu.smpl_corrections()
    return np.stack([(np.eye(3) if p < 0 else c[p]) @ c[j].T for j, p in enumerate(sk.PARENTS)])


def test_rest_corrections_are_the_known_angles():
    """SMPL's rest against the exact T-pose, bone by bone (the figures of the issue)."""
    c = hu.rest_corrections(hu.FULL)
    deg = {b: np.degrees(np.arccos(np.clip((np.trace(c[i]) - 1) / 2, -1, 1))) for i, b in enumerate(hu.FULL.bones)}
    for bone, lo, hi in (("leftUpperArm", 6, 8), ("rightUpperArm", 6, 8), ("leftShoulder", 21, 23),
                         ("rightShoulder", 22, 23.5), ("leftUpperLeg", 6, 7), ("leftLowerLeg", 5, 6),
                         ("neck", 29, 31), ("leftFoot", 18, 19.5), ("rightFoot", 14.5, 15.5)):
        assert lo <= deg[bone] <= hi, (bone, deg[bone])
    assert deg["head"] == 0.0 and deg["leftToes"] == 0.0
    # a foot's correction only turns it about the vertical: the sole stays flat
    foot = c[hu.FULL.index("leftFoot")]
    np.testing.assert_allclose(foot @ [0.0, 1.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)


def test_an_exact_tpose_sends_identity_and_smpl_rest_does_not():
    rot = exact_tpose()
    joints = sk.fk_np(rot[None])[0]
    local = hu.tpose_rotations(joints, rot)
    np.testing.assert_allclose(local, np.broadcast_to(np.eye(3), local.shape), atol=1e-12)
    # the arms straight out, the legs straight down
    for a, b, d in ((16, 20, [1, 0, 0]), (17, 21, [-1, 0, 0]), (1, 7, [0, -1, 0]), (2, 8, [0, -1, 0])):
        np.testing.assert_allclose(sk.unit_np(joints[b] - joints[a]), d, atol=1e-12)
    rest = hu.tpose_rotations(sk.rest_pose(), np.broadcast_to(np.eye(3), (24, 3, 3)))
    arm = hu.FULL.index("leftUpperArm")
    assert np.degrees(np.arccos((np.trace(rest[arm]) - 1) / 2)) > 5


def test_tpose_bvh_rotations_give_the_same_joints(dance):
    """`to_tpose` + `tpose_offsets`: forward kinematics on the T-pose skeleton = the dance."""
    joints, rot = dance
    fk = sk.fk_np(hu.to_tpose(rot), joints[:, 0], offsets=hu.tpose_offsets())
    assert np.abs(fk - joints).max() < 1e-5
    off = hu.tpose_offsets()
    np.testing.assert_allclose(sk.unit_np(off[18]), [1, 0, 0], atol=1e-12)     # elbow out along +x
    np.testing.assert_allclose(sk.unit_np(off[4]), [0, -1, 0], atol=1e-12)     # knee straight down
    np.testing.assert_allclose(np.linalg.norm(off, axis=1), np.linalg.norm(sk.OFFSETS, axis=1), atol=1e-12)


def test_every_bone_points_along_the_dancers_on_an_exact_tpose_humanoid(dance):
    """Applied to an exact-T-pose humanoid with SMPL's bone lengths (and, the same rotations, with
    other proportions), the local rotations point every bone along the dancer's, for a rigged
    model's rotations and for IK of its joints."""
    joints, rot = dance
    for rotations in (rot, None):
        for layout in (hu.FULL, hu.VMC_DEFAULT):
            world = hu.world_rotations(hu.tpose_rotations(joints, rotations, layout), layout.parents)
            want = hu.aims(joints, hu.humanoid_world(joints, rotations, layout), layout)
            for i, b in enumerate(layout.bones):
                if b in hu.LEAVES:
                    continue
                got = world[:, i] @ hu.TPOSE_AIM[b]
                assert hu.angle_deg(got, want[:, i]).max() < 1e-4, b
    # the merged chest of a layout without upperChest points from spine2 to the neck
    lay = hu.VMC_DEFAULT
    world = hu.humanoid_world(joints, rot, lay)
    chest = world[:, lay.index("chest")] @ [0.0, 1.0, 0.0]
    assert hu.angle_deg(chest, joints[:, 12] - joints[:, 6]).max() < 1e-4


def test_layout_errors_name_the_bones():
    with pytest.raises(MidgetError, match="missing required leftFoot"):
        hu.Layout(tuple(b for b in hu.BONES if b != "leftFoot"))
    with pytest.raises(MidgetError, match="unknown name 'tail'"):
        hu.Layout(hu.BONES + ("tail",))


# ----------------------------------------------------------------------------- the dances

@pytest.fixture(scope="module")
def dances():
    """Whole generated dances of the shipped (rigged) model: two songs, 8 s each (960 frames)."""
    from midget.bundle import load_bundle
    from midget.data.synthetic import render_song
    from midget.generate import generate
    from midget.options import GenerationOptions

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        bundle = load_bundle("default")
        out = []
        for style, seed in (("house", 3), ("hiphop", 5)):
            audio, sr = render_song(style, 8.0, seed=seed)
            m = generate(bundle, audio, sr, options=GenerationOptions(seed=seed))
            assert m.rotations is not None
            out.append((m.joints.astype(np.float64), m.rotations.astype(np.float64)))
    finally:
        torch.set_num_threads(n)
    return out


@pytest.fixture(scope="module")
def dance(dances):
    return dances[0]


# ----------------------------------------------------------------------------- an EVMC4U-like receiver

def unity_matrix(q) -> np.ndarray:
    """Rotation matrix of a Unity quaternion (x, y, z, w), acting on Unity coordinates."""
    x, y, z, w = q
    return sk.quat_to_matrix(torch.tensor([w, x, y, z], dtype=torch.float64)).numpy()


def reflect_x(p: np.ndarray) -> np.ndarray:
    """SMPL's frame <-> Unity's (the x reflection; its own inverse)."""
    return np.asarray(p) * [-1.0, 1.0, 1.0]


class UnityAvatar:
    """An avatar as a Unity receiver holds it: its humanoid bones' bind positions in Unity's
    frame, taken from the file's own coordinates the way UniVRM imports them (VRM 0.x: z
    reversed; a +z-facing glTF: x reversed), and its mesh for the floor check."""

    def __init__(self, path, normalised: bool = False):
        self.avatar = a = load_avatar(path)
        self.rest = rest = a.rest
        lay = rest.layout
        self.sole = {b: (rest.position(b.replace("Foot", "Toes")) - rest.position(b)) * [1.0, 0.0, 1.0]
                     for b in lay.bones if b.endswith("Foot")}
        self.tips = {b: rest.hand_tips[b] - rest.position(b) for b in rest.hand_tips}
        if not normalised:
            vrm0 = path.suffix == ".vrm"
            raw = {b: a.facing.T @ rest.position(b) for b in lay.bones}       # the file's own coordinates
            to_unity = (lambda p: p * [1.0, 1.0, -1.0]) if vrm0 else (lambda p: p * [-1.0, 1.0, 1.0])
            self.bind = {hu.UNITY[b]: to_unity(p) for b, p in raw.items()}
        else:
            # its bones laid out again along the exact T-pose, each at its own length: the avatar
            # as a receiver that normalises its humanoid to the exact T-pose holds it
            t = hu.bind_corrections(rest)
            pos = {}
            for i, (b, p) in enumerate(zip(lay.bones, lay.parents)):
                pos[b] = (rest.positions[i] if p < 0 else
                          pos[lay.bones[p]] + t[p] @ (rest.positions[i] - rest.positions[p]))
            self.bind = {hu.UNITY[b]: reflect_x(v) for b, v in pos.items()}
            self.sole = {b: t[lay.index(b)] @ v for b, v in self.sole.items()}
            self.tips = {b: t[lay.index(b)] @ v for b, v in self.tips.items()}
        self.parent = {hu.UNITY[b]: (None if p < 0 else hu.UNITY[lay.bones[p]])
                       for b, p in zip(lay.bones, lay.parents)}

    def pose(self, got, hips_scale: float = 1.0):
        """World rotations and positions {bone: (N, X)} (Unity) from one received bundle."""
        root = next(args for addr, args in got if addr == "/VMC/Ext/Root/Pos")
        bones = {args[0]: args[1:] for addr, args in got if addr == "/VMC/Ext/Bone/Pos"}
        root_p, root_r = np.array(root[1:4]), unity_matrix(root[4:8])
        world = {}
        for name, bind in self.bind.items():                  # parents first
            q = bones[name][3:] if name in bones else (0.0, 0.0, 0.0, 1.0)
            parent = self.parent[name]
            if parent is None:
                n = root_r @ unity_matrix(q)
                x = root_p + root_r @ (np.array(bones[name][:3]) * hips_scale)
            else:
                pn, px = world[parent]
                n = pn @ unity_matrix(q)
                x = px + pn @ (bind - self.bind[parent])        # the avatar's own bones
            world[name] = (n, x)
        return world

    def lowest_foot(self, world) -> float:
        """The lowest point of the skinned mesh's feet (y, SMPL's frame) in the received pose."""
        lay = self.rest.layout
        a = np.stack([reflect_x_rot(world[hu.UNITY[n]][0]) for n in lay.bones])
        x = np.stack([reflect_x(world[hu.UNITY[n]][1]) for n in lay.bones])
        return lowest_foot(self.avatar, a, x)


def reflect_x_rot(n: np.ndarray) -> np.ndarray:
    m = np.diag([-1.0, 1.0, 1.0])
    return m @ n @ m


def avatar_aims(av: UnityAvatar, world) -> dict:
    """The posed avatar's aim of each bone in SMPL's frame: the line to the next bone of its
    chain, the hip line, a hand to its middle finger, a foot's sole (its bind sole turned)."""
    lay = av.rest.layout
    pos = {b: reflect_x(world[hu.UNITY[b]][1]) for b in lay.bones}
    rot = {b: reflect_x_rot(world[hu.UNITY[b]][0]) for b in lay.bones}
    out = {"hips": pos["leftUpperLeg"] - pos["rightUpperLeg"]}
    for b in lay.bones:
        if b in ("hips", "head") or b.endswith("Toes"):
            continue
        if b.endswith("Foot"):
            out[b] = rot[b] @ av.sole[b]
        elif b.endswith("Hand"):
            out[b] = rot[b] @ av.tips[b]
        else:
            out[b] = pos[lay.tip(b)] - pos[b]
    return out


SEGMENTS = {"hips": (2, 1), "spine": (3, 6), "neck": (12, 15),
            "leftShoulder": (13, 16), "leftUpperArm": (16, 18), "leftLowerArm": (18, 20), "leftHand": (20, 22),
            "rightShoulder": (14, 17), "rightUpperArm": (17, 19), "rightLowerArm": (19, 21), "rightHand": (21, 23),
            "leftUpperLeg": (1, 4), "leftLowerLeg": (4, 7), "rightUpperLeg": (2, 5), "rightLowerLeg": (5, 8)}


def dancer_aims(joints: np.ndarray, rot: np.ndarray, layout) -> dict:
    """The dancer's bones, computed here from its joints and rotations: chest to the neck when
    the avatar has no upper chest, each foot's sole its rest sole (seen from above) turned."""
    out = {b: joints[:, b_] - joints[:, a] for b, (a, b_) in SEGMENTS.items()}
    out["chest"] = joints[:, 9 if "upperChest" in layout.bones else 12] - joints[:, 6]
    world = hu.world_rotations(rot)
    rest = sk.rest_pose()
    for side, ankle, toe in (("left", 7, 10), ("right", 8, 11)):
        sole = (rest[toe] - rest[ankle]) * [1.0, 0.0, 1.0]
        out[f"{side}Foot"] = world[:, ankle] @ sole
    return out


@pytest.fixture(scope="module")
def osc():
    with osc_receiver() as receiver:
        yield receiver


def receive(osc, sender, joints, rotations):
    srv, got = osc
    got.clear()
    th = threading.Thread(target=srv.handle_request)
    th.start()
    sender.send_pose(joints, t=0.0, rotations=rotations)
    th.join()
    return list(got)


def figures(osc, av: UnityAvatar, dances, rest, step: int = 3, floor: bool = True) -> dict:
    """Per bone angles (degrees, all frames) and floor heights of the avatar posed through VMC."""
    sender = vmc.VMCSender(f"127.0.0.1:{osc[0].server_address[1]}", rest=rest)
    scale = 1.0 if isinstance(rest, hu.AvatarRest) else av.rest.leg_length / hu.SMPL_LEG
    angles: dict[str, list] = {}
    planted, lowest = [], []
    for joints, rot in dances:
        want = dancer_aims(joints, rot, av.rest.layout)
        toes_y = joints[:, [10, 11], 1]
        speed = np.r_[0.0, np.linalg.norm(np.diff(joints[:, [10, 11]], axis=0)[..., [0, 2]], axis=-1).min(1) * 60]
        for t in range(0, len(joints), step):
            world = av.pose(receive(osc, sender, joints[t], rot[t]), hips_scale=scale)
            got = avatar_aims(av, world)
            for b, v in got.items():
                angles.setdefault(b, []).append(float(hu.angle_deg(v, want[b][t])))
            if not floor:
                continue
            low = av.lowest_foot(world)
            lowest.append(low)
            if toes_y[t].min() < 0.005 and speed[t] < 0.1:         # a foot planted on the floor
                planted.append(low)
        sender.sent = 0
    sender.close()
    return {"angles": {b: np.array(v) for b, v in angles.items()}, "planted": np.array(planted),
            "lowest": np.array(lowest)}


def table(name: str, before: dict, after: dict) -> str:
    lines = [f"{name}: bone            before median/worst   after median/worst (degrees)"]
    for b in after["angles"]:
        x, y = before["angles"][b], after["angles"][b]
        lines.append(f"  {b:15s} {np.median(x):8.1f} {x.max():6.1f}        {np.median(y):8.2f} {y.max():6.2f}")
    for label, f in (("before", before), ("after", after)):
        p = f["planted"]
        lines.append(f"  floor {label}: planted feet {len(p)} frames, lowest point median {1000 * np.median(p):+.1f} mm, "
                     f"|worst| {1000 * np.abs(p).max():.1f} mm; all frames lowest {1000 * f['lowest'].min():+.1f} mm")
    return "\n".join(lines)


@pytest.mark.parametrize("name", list(AVATARS))
def test_the_avatar_faces_unity_forward_with_its_left_at_minus_x(name):
    """Read the way UniVRM imports it, each avatar faces +Z with its left leg at -X; the loader's
    SMPL frame is that, reflected in x, and the sent LeftUpperLeg position has x < 0."""
    av = UnityAvatar(AVATARS[name])
    assert av.bind["LeftUpperLeg"][0] < 0 < av.bind["RightUpperLeg"][0]
    assert av.bind["LeftToes"][2] > av.bind["LeftFoot"][2]
    for b in av.rest.layout.bones:
        np.testing.assert_allclose(reflect_x(av.rest.position(b)), av.bind[hu.UNITY[b]], atol=1e-6)
    root, bones = vmc.vmc_pose(sk.rest_pose() - [0, sk.rest_pose()[:, 1].min(), 0])
    leg = dict((n, p) for n, p, _ in bones)["LeftUpperLeg"]
    assert vmc.to_unity_position(leg)[0] < 0


@pytest.mark.parametrize("name", list(AVATARS))
def test_the_avatar_dances_the_dancers_pose_through_vmc(osc, dances, name, capsys):
    """After: every bone within 2 degrees of the dancer's (median and worst over the dances),
    the planted feet on the floor within 2 cm, never more than 2 cm below. Before (SMPL's rest):
    bones far off."""
    av = UnityAvatar(AVATARS[name])
    before = figures(osc, av, dances, vmc.REST_SMPL)
    after = figures(osc, av, dances, av.rest)
    with capsys.disabled():
        print("\n" + table(name, before, after))
    assert len(after["planted"]) > 30 and len(after["lowest"]) > 300
    for b, a in after["angles"].items():
        assert a.max() < ANGLE_TOL, (b, a.max())
    assert np.abs(after["planted"]).max() < FLOOR_TOL
    assert after["lowest"].min() > -FLOOR_TOL
    worst_before = max(a.max() for a in before["angles"].values())
    assert worst_before > 10                             # the test can tell SMPL's rest from the T-pose


@pytest.mark.parametrize("name", list(AVATARS))
def test_the_tpose_output_fits_any_exact_tpose_avatar(osc, dances, name, capsys):
    """The avatar-independent output (rest "tpose", VMC's default) on each avatar normalised to
    the exact T-pose (its own bone lengths, laid along the T-pose): every bone within 2 degrees.
    On the avatar's raw bind pose the same rotations are off by that bind pose's own deviation
    from the T-pose (printed)."""
    normalised = figures(osc, UnityAvatar(AVATARS[name], normalised=True), dances, vmc.REST_TPOSE, step=6,
                         floor=False)
    raw = figures(osc, UnityAvatar(AVATARS[name]), dances, vmc.REST_TPOSE, step=6, floor=False)
    with capsys.disabled():
        print(f"\n{name}, rest tpose: worst angle on the normalised avatar "
              f"{max(a.max() for a in normalised['angles'].values()):.2f} deg; on its raw bind pose, per bone "
              + ", ".join(f"{b} {np.median(a):.1f}" for b, a in raw["angles"].items()))
    for b, a in normalised["angles"].items():
        assert a.max() < ANGLE_TOL, (b, a.max())


def test_bind_corrections_are_the_avatars_known_deviations():
    """Godette's bind pose against the exact T-pose: arms 4 degrees low, thighs 10 degrees out."""
    av = load_avatar(GODETTE)
    t = hu.bind_corrections(av.rest)
    deg = {b: np.degrees(np.arccos(np.clip((np.trace(t[i]) - 1) / 2, -1, 1)))
           for i, b in enumerate(av.rest.layout.bones)}
    assert 3.5 < deg["leftUpperArm"] < 4.5 and 9.5 < deg["leftUpperLeg"] < 10.5
    assert deg["head"] == 0.0 and deg["hips"] < 0.1
