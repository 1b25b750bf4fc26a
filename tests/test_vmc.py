import threading

import numpy as np
import pytest
import torch

from app import vmc
from conftest import osc_receiver
from midget import humanoid as hu
from midget import skeleton as sk
from midget.errors import MidgetError
from midget.options import GenerationOptions


def known_pose():
    """A pose whose local rotations IK recovers exactly: a root turn and swings
    perpendicular to the bones (twist about a bone is not observable)."""
    rot = torch.eye(3, dtype=torch.float64).repeat(24, 1, 1)
    rot[0] = sk.axis_angle_to_matrix(torch.tensor([0.0, np.radians(30), 0.0], dtype=torch.float64))
    for j, child, angle in ((16, 18, -1.0), (4, 7, 0.8)):
        off = sk.OFFSETS[child] / np.linalg.norm(sk.OFFSETS[child])
        axis = np.cross(off, [0.0, 0.0, 1.0])
        axis /= np.linalg.norm(axis)
        rot[j] = sk.axis_angle_to_matrix(torch.as_tensor(axis * angle))
    root = torch.tensor([0.5, 0.9, -0.2], dtype=torch.float64)
    return sk.fk(rot[None], root[None])[0].numpy(), rot.numpy(), root.numpy()


@pytest.fixture
def server():
    with osc_receiver() as receiver:
        yield receiver


def receive_one(srv):
    t = threading.Thread(target=srv.handle_request)
    t.start()
    return t


def unity_matrix(q_unity) -> np.ndarray:
    """Rotation matrix of a Unity quaternion (x, y, z, w), acting on Unity (left-handed)
    coordinates with the usual formula (test_unity_conversion_preserves_rotation_action)."""
    x, y, z, w = q_unity
    return sk.quat_to_matrix(torch.tensor([w, x, y, z], dtype=torch.float64)).numpy()


def back(q_unity) -> np.ndarray:
    """Unity (x, y, z, w) left-handed -> the right-handed rotation matrix it was sent from (the
    x reflection undone: (w, x, -y, -z))."""
    x, y, z, w = q_unity
    return sk.quat_to_matrix(torch.tensor([w, x, -y, -z], dtype=torch.float64)).numpy()


def send_and_receive(srv, joints, t=1.25, rotations=None, **kwargs):
    """One bundle through a real socket; `kwargs` for the sender (floor, rest)."""
    sender = vmc.VMCSender(f"127.0.0.1:{srv.server_address[1]}", **kwargs)
    th = receive_one(srv)
    sender.send_pose(joints, t=t, rotations=rotations)
    th.join()
    return sender


def test_vmc_bundle_reaches_a_local_receiver(server):
    """The default bundle: the T-pose humanoid's 21 bones (no UpperChest), in Unity's frame
    (facing +Z, the dancer's left at -X), each rotation the T-pose retarget's."""
    srv, got = server
    joints, rot, root = known_pose()
    sender = send_and_receive(srv, joints, rotations=rot)
    addrs = [a for a, _ in got]
    assert addrs[:4] == ["/VMC/Ext/T", "/VMC/Ext/OK", "/VMC/Ext/Root/Pos", "/VMC/Ext/Bone/Pos"]
    assert got[0][1] == (1.25,) and got[1][1] == (1,)
    bones = {args[0]: args[1:] for a, args in got if a == "/VMC/Ext/Bone/Pos"}
    layout = hu.VMC_DEFAULT
    assert set(bones) == {hu.UNITY[b] for b in layout.bones} and len(bones) == 21 and "UpperChest" not in bones
    assert all(isinstance(v, float) for args in bones.values() for v in args)
    name, *vals = got[2][1]
    assert name == "root"
    # the root: the pelvis's horizontal position on the floor (y = 0), x reflected, no rotation
    np.testing.assert_allclose(vals, [-root[0], 0.0, root[2], 0.0, 0.0, 0.0, 1.0], atol=1e-6)
    # the hips: the pelvis height above it
    np.testing.assert_allclose(bones["Hips"][:3], [0.0, root[1], 0.0], atol=1e-6)
    # the dancer's left leg hangs at Unity's -X (its left at rest), its feet forward at +Z
    assert bones["LeftUpperLeg"][0] < -0.05 and bones["RightUpperLeg"][0] > 0.05
    assert bones["LeftToes"][2] > 0.1
    local = hu.tpose_rotations(joints, rot, layout)
    for i, b in enumerate(layout.bones):
        np.testing.assert_allclose(back(bones[hu.UNITY[b]][3:]), local[i], atol=1e-5)
    assert sender.sent == 1 and sender.errors == 0


UNITY_NAME = {sk.JOINT_NAMES.index(j): b for j, b in vmc.SMPL_TO_UNITY.items()}    # 22 joints
POSE_TOL_M = 1e-6


def humanoid(got, root_position=True, root_rotation=True, bone_positions=True) -> np.ndarray:
    """Pose an avatar from received VMC messages (rest "smpl") as EVMC4U does, and return its joints.

    The avatar: a humanoid whose bones are SMPL's rest offsets (in Unity coordinates) and
    whose rest pose has every local rotation the identity. Root/Pos sets the avatar root
    transform's local position and rotation (each unless ignored, as EVMC4U's
    RootPositionSynchronize / RootRotationSynchronize allow); each Bone/Pos sets that
    bone's local rotation and, with `bone_positions` (BonePositionSynchronize), its local
    position. World transforms compose parent then local; the result goes back from
    Unity's left-handed frame (the x reflection). Returns (22, 3) right-handed joints in the
    order of UNITY_NAME."""
    root = next(args for a, args in got if a == "/VMC/Ext/Root/Pos")
    bones = {args[0]: args[1:] for a, args in got if a == "/VMC/Ext/Bone/Pos"}
    root_p = np.array(root[1:4]) if root_position else np.zeros(3)
    root_r = unity_matrix(root[4:8]) if root_rotation else np.eye(3)
    world = {}
    for j, name in UNITY_NAME.items():                     # SMPL order: parents first
        p, q = bones[name][:3], bones[name][3:]
        rest = vmc.to_unity_position(sk.OFFSETS[j]) if j else np.array([0.0, 0.96, 0.0])  # its own hip height
        local_p = np.array(p) if bone_positions else rest
        parent_p, parent_r = (root_p, root_r) if j == 0 else world[sk.PARENTS[j]]
        world[j] = (parent_p + parent_r @ local_p, parent_r @ unity_matrix(q))
    return np.stack([vmc.to_unity_position(world[j][0]) for j in UNITY_NAME])


def standing_pose():
    """known_pose lowered until its lower toe touches the floor (y = 0)."""
    joints, _, _ = known_pose()
    return joints - np.array([0.0, joints[[10, 11], 1].min(), 0.0])


def test_a_receiver_poses_the_avatar_standing_on_the_floor(server):
    """The EVMC4U semantics on the sent bundle give the sent joints back, feet on the floor.
    Tolerance 0.001 mm: OSC floats are float32 (about 6e-8 relative, so under 1e-7 m on a
    value of a metre), composed through at most eight bones from the root; the error
    measured is about 3e-5 mm."""
    srv, got = server
    joints = standing_pose()
    send_and_receive(srv, joints, rest=vmc.REST_SMPL)
    bones = {args[0]: args[1:] for a, args in got if a == "/VMC/Ext/Bone/Pos"}
    for j, name in UNITY_NAME.items():                     # the avatar's own bones were sent
        if j:
            np.testing.assert_allclose(bones[name][:3], vmc.to_unity_position(sk.OFFSETS[j]), atol=1e-7)
    posed = humanoid(got)
    np.testing.assert_allclose(posed, joints[list(UNITY_NAME)], atol=POSE_TOL_M)
    toes = [list(UNITY_NAME).index(j) for j in (10, 11)]
    assert abs(posed[toes, 1].min()) < POSE_TOL_M           # on the floor, not a hip height above it
    # ignoring the root's rotation still turns the body (the hips carry it) ...
    np.testing.assert_allclose(humanoid(got, root_rotation=False), posed, atol=POSE_TOL_M)
    # ... and ignoring its position dances in place: the pelvis over the avatar's origin
    in_place = humanoid(got, root_position=False)
    np.testing.assert_allclose(in_place, posed - [joints[0, 0], 0.0, joints[0, 2]], atol=POSE_TOL_M)
    # without bone positions the avatar's own bones are used: the same, but for the hips height
    own = humanoid(got, bone_positions=False)
    np.testing.assert_allclose(own - own[0], posed - posed[0], atol=POSE_TOL_M)


def test_a_floor_elsewhere_is_subtracted(server):
    """Poses standing on y = 0.9 with floor=0.9: the avatar's toes touch its floor."""
    srv, got = server
    joints = standing_pose() + [0.0, 0.9, 0.0]
    send_and_receive(srv, joints, floor=0.9, rest=vmc.REST_SMPL)
    posed = humanoid(got)
    np.testing.assert_allclose(posed, joints[list(UNITY_NAME)] - [0.0, 0.9, 0.0], atol=POSE_TOL_M)


def tpose_humanoid(got) -> dict:
    """Pose an exact-T-pose humanoid (its bones the sent local positions: the T-pose with SMPL's
    bone lengths) from a default bundle as EVMC4U does; {bone: (world rotation, position)} in
    SMPL's frame."""
    root = next(args for a, args in got if a == "/VMC/Ext/Root/Pos")
    bones = {args[0]: args[1:] for a, args in got if a == "/VMC/Ext/Bone/Pos"}
    lay = hu.VMC_DEFAULT
    world = {}
    for b, p in zip(lay.bones, lay.parents):
        pos, q = np.array(bones[hu.UNITY[b]][:3]), bones[hu.UNITY[b]][3:]
        parent_r, parent_p = (unity_matrix(root[4:8]), np.array(root[1:4])) if p < 0 else world[lay.bones[p]]
        world[b] = (parent_r @ unity_matrix(q), parent_p + parent_r @ pos)
    m = np.diag([-1.0, 1.0, 1.0])
    return {b: (m @ r @ m, vmc.to_unity_position(x)) for b, (r, x) in world.items()}


def test_an_exact_tpose_receiver_reproduces_the_dancer(server):
    """On a humanoid whose identity is the exact T-pose, the default bundle puts the hips and
    legs exactly where the dancer's are (a toe on the floor), and every bone along the dancer's
    (with the twist the model's rotations give)."""
    srv, got = server
    joints, rot = twisted_pose()
    joints = joints - [0.0, joints[[10, 11], 1].min(), 0.0]
    send_and_receive(srv, joints, rotations=rot)
    posed = tpose_humanoid(got)
    lay = hu.VMC_DEFAULT
    for b in ("hips", "leftUpperLeg", "leftLowerLeg", "leftFoot", "leftToes", "rightLowerLeg", "rightToes"):
        np.testing.assert_allclose(posed[b][1], joints[hu.JOINT[b]], atol=POSE_TOL_M)
    assert abs(min(posed["leftToes"][1][1], posed["rightToes"][1][1])) < POSE_TOL_M
    want = hu.humanoid_world(joints, rot, lay)
    for i, b in enumerate(lay.bones):
        np.testing.assert_allclose(posed[b][0], want[i], atol=1e-5)
    # the head's nod travels (IK would leave the head square on the neck)
    head = lay.index("head")
    local = hu.tpose_rotations(joints, rot, lay)[head]
    assert np.abs(local - hu.tpose_rotations(joints, None, lay)[head]).max() > 0.3


# ----------------------------------------------------------------------------- a rigged model's rotations

def twisted_pose():
    """A pose IK cannot give back: the left upper arm twisted about its own bone, the head
    nodding (a leaf: IK gives it none), the left wrist bent, a knee bent, the body turned."""
    rot = torch.eye(3, dtype=torch.float64).repeat(24, 1, 1)
    arm = sk.OFFSETS[18] / np.linalg.norm(sk.OFFSETS[18])
    for j, aa in ((0, [0.0, np.radians(30), 0.0]), (16, 0.9 * arm), (15, [0.5, 0.0, 0.0]),
                  (20, [0.0, 0.0, 0.7]), (4, [0.8, 0.0, 0.0])):
        rot[j] = sk.axis_angle_to_matrix(torch.as_tensor(aa, dtype=torch.float64))
    root = torch.tensor([0.5, 0.9, -0.2], dtype=torch.float64)
    return sk.fk(rot[None], root[None])[0].numpy(), rot.numpy()


def received_rotations(got) -> dict:
    """Bone name -> the right-handed local rotation matrix it was sent from."""
    return {args[0]: back(args[4:8]) for a, args in got if a == "/VMC/Ext/Bone/Pos"}


def test_a_rigged_models_rotations_are_sent_as_they_are(server):
    """With the model's rotations every bone carries exactly its local rotation (twist and the
    head's nod included); without them IK gives the same joints but other rotations."""
    srv, got = server
    joints, rot = twisted_pose()
    send_and_receive(srv, joints, rotations=rot, rest=vmc.REST_SMPL)
    sent = received_rotations(got)
    for j, name in UNITY_NAME.items():
        np.testing.assert_allclose(sent[name], rot[j], atol=1e-6)
    np.testing.assert_allclose(humanoid(got), joints[list(UNITY_NAME)], atol=POSE_TOL_M)
    got.clear()
    send_and_receive(srv, joints, rest=vmc.REST_SMPL)                     # a "joints" model: IK
    ik = received_rotations(got)
    np.testing.assert_allclose(ik["Head"], np.eye(3), atol=1e-6)          # IK leaves a leaf alone
    assert np.abs(ik["Head"] - rot[15]).max() > 0.4 and np.abs(ik["LeftUpperArm"] - rot[16]).max() > 0.4
    np.testing.assert_allclose(humanoid(got), joints[list(UNITY_NAME)], atol=POSE_TOL_M)
    with pytest.raises(MidgetError, match=r"VMC pose: rotations have shape \(23, 3, 3\), expected \(24, 3, 3\)"):
        vmc.vmc_pose(joints, rotations=rot[:23])


def bone_cv(joints: np.ndarray, bones) -> float:
    """The largest coefficient of variation over frames of the bones (child, parent) of (T, J, 3)."""
    lengths = np.stack([np.linalg.norm(joints[:, c] - joints[:, p], axis=-1) for c, p in bones], -1)  # (T, B)
    return float((lengths.std(0) / lengths.mean(0)).max())


def test_a_rigged_session_is_one_pose_on_every_live_path(server, tmp_path):
    """One live session of a rigged model: the window's poses (at whole frames and between
    them, where the renderer samples), the VMC bundles as a receiver poses its avatar with
    them, the recorded session.npz (what session.mp4 is rendered from) and the recorded BVH
    read back through its forward kinematics are the same pose, and every path keeps SMPL's
    bone lengths. The VMC rotations are the model's (its head's nod), not IK's."""
    from app.audio_input import ArraySource
    from app.engine import Engine
    from app.recorder import NPZ, ROTATIONS, Recorder
    from midget.audio.signals import click_track
    from midget.data.bvh import read_bvh, smpl_joints
    from test_rig import rig_bundle

    srv, got = server
    sr = 48000
    eng = Engine(rig_bundle(), ArraySource(click_track(120, 2.0, sr)[0], sr, blocksize=512), GenerationOptions(seed=0))
    rec = Recorder(tmp_path / "s", eng, realtime=False, say=lambda _: None).start()
    eng.run_virtual()
    rec.stop()
    assert rec.wait(30) and not rec.error and (tmp_path / "s" / ROTATIONS).is_file()
    with np.load(tmp_path / "s" / NPZ) as z:
        npz, npz_rot = z["joints"], z["rotations"]                         # (T, 24, 3), (T, 24, 3, 3)
    bvh = smpl_joints(read_bvh(tmp_path / "s" / "dancer_0.bvh"))           # (T, 24, 3)
    frames = len(npz)
    assert frames == 120 and bvh.shape == npz.shape and npz_rot.shape == (frames, 24, 3, 3)

    whole = np.array([eng.timeline.sample_pose(f)[0][0] for f in range(frames)])   # (T, 24, 3)
    assert np.array_equal(whole, npz)                                      # the window = the recording
    fk = sk.fk(torch.as_tensor(npz_rot, dtype=torch.float64), torch.as_tensor(npz[:, 0], dtype=torch.float64))
    d_fk = np.abs(fk.numpy() - npz).max()
    d_bvh = np.abs(bvh - npz).max()

    shown, posed, d_vmc, d_rot, heads = [], [], 0.0, 0.0, []
    for f in np.arange(0.0, frames - 1, 2.9):                              # whole and fractional frames
        joints, rot, _ = eng.timeline.sample_pose(f)                        # (1, 24, 3), (1, 24, 3, 3)
        got.clear()
        send_and_receive(srv, joints[0], t=f / 60, rotations=rot[0], rest=vmc.REST_SMPL)
        shown.append(joints[0])
        posed.append(humanoid(got))
        d_vmc = max(d_vmc, np.abs(posed[-1] - joints[0, list(UNITY_NAME)]).max())
        sent = received_rotations(got)
        d_rot = max(d_rot, max(np.abs(sent[n] - rot[0, j]).max() for j, n in UNITY_NAME.items()))
        heads.append(np.abs(sent["Head"] - np.eye(3)).max())
    print(f"max differences: window-VMC {d_vmc * 1000:.4f} mm, npz-FK(npz rotations) {d_fk * 1000:.4f} mm, "
          f"npz-BVH {d_bvh * 1000:.4f} mm; VMC rotations {d_rot:.1e}")
    assert len(posed) == 42 and d_vmc < 1e-3 and d_fk < 1e-3 and d_bvh < 1e-3
    assert d_rot < 1e-5 and max(heads) > 1e-3                              # the model's head, not IK's identity

    smpl_bones = [(j, p) for j, p in enumerate(sk.PARENTS) if p >= 0]
    unity = list(UNITY_NAME)
    vmc_bones = [(unity.index(j), unity.index(sk.PARENTS[j])) for j in unity if j]
    cvs = {"window": bone_cv(np.array(shown), smpl_bones), "vmc": bone_cv(np.array(posed), vmc_bones),
           "npz": bone_cv(npz, smpl_bones), "bvh": bone_cv(bvh, smpl_bones)}
    print("bone CV, worst bone:", ", ".join(f"{k} {v:.1e}" for k, v in cvs.items()))
    assert max(cvs.values()) < 1e-5                                        # float32 rounding


def test_a_joints_model_still_goes_through_ik(server):
    """The live path of a "joints" model: no rotations leave the engine, VMC sends IK's."""
    from app.audio_input import ArraySource
    from app.engine import Engine
    from conftest import tiny_bundle
    from midget.audio.signals import click_track

    srv, got = server
    eng = Engine(tiny_bundle(), ArraySource(click_track(120, 1.0, 48000)[0], 48000), GenerationOptions(seed=0))
    eng.run_virtual()
    joints, rot = eng.pose_rotations_now()
    assert joints.shape == (1, 24, 3) and rot is None
    send_and_receive(srv, joints[0], rotations=rot, rest=vmc.REST_SMPL)
    ik, _ = sk.ik(torch.as_tensor(joints[0], dtype=torch.float64))
    sent = received_rotations(got)
    for j, name in UNITY_NAME.items():
        np.testing.assert_allclose(sent[name], ik[j].numpy(), atol=1e-6)
    np.testing.assert_allclose(sent["Head"], np.eye(3), atol=1e-6)


def test_plain_osc_frame(server):
    srv, got = server
    joints, _, _ = known_pose()
    sender = vmc.OSCSender(f"127.0.0.1:{srv.server_address[1]}")
    t = receive_one(srv)
    sender.send_frame([joints, joints + 1], bpm=124.0, beat=True, phase=0.25)
    t.join()
    d = dict(got)
    np.testing.assert_allclose(d["/midget/dancer/1/joints"], (joints + 1).reshape(-1), atol=1e-6)
    assert d["/midget/bpm"] == (124.0,) and d["/midget/beat"] == (1,) and d["/midget/phase"] == (0.25,)


def test_unity_conversion_preserves_rotation_action():
    # rotating a vector in the right-handed frame then flipping z equals flipping then
    # applying the converted quaternion in the left-handed frame
    q = sk.axis_angle_to_quat(torch.tensor([0.3, -0.7, 0.5], dtype=torch.float64)).numpy()
    v = np.array([0.2, 0.5, -0.9])
    r = sk.quat_to_matrix(torch.as_tensor(q)).numpy()
    x, y, z, w = vmc.to_unity_quat(q)
    # a left-handed quaternion acts with the same formula on left-handed coordinates
    ru = sk.quat_to_matrix(torch.tensor([w, x, y, z])).numpy()
    np.testing.assert_allclose(ru @ vmc.to_unity_position(v), vmc.to_unity_position(r @ v), atol=1e-12)


@pytest.mark.parametrize("spec,match", [
    ("127.0.0.1:notaport", "port must be a number"),
    ("127.0.0.1:70000", "port must be 1-65535"),
    (":9000", "missing host"),
    ("no-such-host.invalid:9000", "does not resolve"),
])
def test_bad_hosts_are_refused(spec, match):
    with pytest.raises(MidgetError, match=match):
        vmc.parse_address(spec, 39539)


def test_address_defaults():
    assert vmc.parse_address("127.0.0.1", 39539) == ("127.0.0.1", 39539)
    assert vmc.parse_address("localhost:39540", 39539)[1] == 39540


def test_the_show_sends_for_the_avatar_it_draws():
    """`midget live --avatar FILE --vmc`: VMC's rest is that avatar's bind pose unless
    --vmc-rest says otherwise; "avatar" without one is a one-line error."""
    from app.live import LiveOptions, vmc_rest
    from conftest import DATA

    godette = str(DATA / "avatars" / "godette.vrm")
    rest = vmc_rest(LiveOptions(avatar=godette))
    assert isinstance(rest, hu.AvatarRest) and rest.name == "godette.vrm" and "upperChest" not in rest.layout.bones
    assert vmc_rest(LiveOptions()) == vmc.REST_TPOSE
    assert vmc_rest(LiveOptions(avatar=godette, vmc_rest="tpose")) == vmc.REST_TPOSE
    assert vmc_rest(LiveOptions(vmc_rest="smpl")) == vmc.REST_SMPL
    with pytest.raises(MidgetError, match="--vmc-rest avatar needs --avatar FILE"):
        vmc_rest(LiveOptions(vmc_rest="avatar"))
    # its bundle: the avatar's own bones and bind offsets, the hips at its scaled height
    joints = standing_pose()
    root, bones = vmc.vmc_pose(joints, rest=rest)
    sent = {name: pos for name, pos, _ in bones}
    assert set(sent) == {hu.UNITY[b] for b in rest.layout.bones}
    np.testing.assert_allclose(sent["LeftLowerArm"], rest.position("leftLowerArm") - rest.position("leftUpperArm"))
    assert sent["Hips"][1] == pytest.approx(rest.scale * joints[0, 1])
    np.testing.assert_allclose(root, [rest.scale * joints[0, 0], 0.0, rest.scale * joints[0, 2]])
