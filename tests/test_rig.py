"""The rigged VQ-VAE (vqvae.pose = "rotations"): a pose on SMPL's skeleton from every decode
path, the 6D <-> rotation <-> joints maps, the rotation-aware augmentation, the foot-contact
labels and loss, training, bundles and generation."""

import dataclasses
import math

import numpy as np
import pytest
import torch

from midget import losses
from midget import skeleton as sk
from midget.audio.features import feature_dim
from midget.audio.signals import click_track
from midget.bundle import Bundle, build_models, build_vqvae, load_bundle, save_bundle
from midget.config import AblationConfig, ModelConfig, load_config, preset
from midget.data import windows as W
from midget.errors import MidgetError
from midget.generate import DanceSession, generate
from midget.models.vqvae import ROT_DOWN_DIM, ROT_UP_DIM, MotionVQVAE
from midget.options import GenerationOptions

BONES = [(j, p) for j, p in enumerate(sk.PARENTS) if p >= 0]
pytestmark = pytest.mark.usefixtures("one_torch_thread")


def rig_cfg(**changes):
    return dataclasses.replace(preset("tiny").vqvae, pose="rotations", **changes)


def seeded_rig(two_codebooks=True, seed=0, **changes) -> MotionVQVAE:
    """A tiny rotations model with random weights, codebooks seeded by one training forward,
    and a non-trivial normalisation."""
    torch.manual_seed(seed)
    vq = MotionVQVAE(rig_cfg(**changes), two_codebooks=two_codebooks)
    g = torch.Generator().manual_seed(seed + 1)
    vq.feat_std.copy_(0.05 + torch.rand(72, generator=g))
    vq.feat_mean.copy_(0.1 * torch.randn(72, generator=g))
    vq.train()
    vq(torch.randn(4, 64, 72, generator=g))
    return vq.eval()


def bone_lengths(joints: torch.Tensor) -> torch.Tensor:
    """(..., 24, 3) -> (..., 23)."""
    return torch.stack([(joints[..., j, :] - joints[..., p, :]).norm(dim=-1) for j, p in BONES], -1)


def assert_smpl_bones(joints: torch.Tensor) -> None:
    want = torch.as_tensor(sk.BONE_LENGTHS[1:], dtype=torch.float32)
    got = bone_lengths(joints.float())
    assert (got - want).abs().max().item() < 2e-6          # float32 rounding on 0.05-0.43 m bones
    cv = got.flatten(0, -2).std(0) / got.flatten(0, -2).mean(0)
    assert cv.max().item() < 1e-5


# ----------------------------------------------------------------------------- skeleton maps

def test_6d_round_trip_and_fk_levels_equal_fk():
    g = torch.Generator().manual_seed(0)
    rot = sk.axis_angle_to_matrix(2.5 * torch.randn(5, 24, 3, generator=g, dtype=torch.float64))
    torch.testing.assert_close(sk.sixd_to_matrix(sk.matrix_to_6d(rot)), rot, atol=1e-12, rtol=0)
    torch.testing.assert_close(sk.fk_levels(rot), sk.fk(rot), atol=1e-12, rtol=0)
    # a known pose: the left elbow bent 90 degrees about +y puts the left wrist behind the elbow
    aa = torch.zeros(24, 3, dtype=torch.float64)
    aa[18, 1] = math.pi / 2
    j = sk.fk_levels(sk.axis_angle_to_matrix(aa))
    o = torch.as_tensor(sk.OFFSETS[20])
    torch.testing.assert_close(j[20] - j[18], torch.stack([o[2], o[1], -o[0]]), atol=1e-12, rtol=0)


def test_decoder_layout_maps_known_rotations_to_their_fk_joints():
    """A decoder output built by hand from known rotations and root values gives back those
    rotations, and joints that are their forward kinematics on the decoded root."""
    vq = seeded_rig()
    g = torch.Generator().manual_seed(3)
    rot = sk.axis_angle_to_matrix(torch.randn(2, 16, 24, 3, generator=g))         # (2, 16, 24, 3, 3)
    d6 = sk.matrix_to_6d(rot) - torch.tensor(sk.IDENTITY_6D)                       # (2, 16, 24, 6)
    root = torch.randn(2, 16, 3, generator=g)                                      # normalised root slot
    y = torch.cat([d6[:, :, list(sk.UPPER)].flatten(-2), root, d6[:, :, list(sk.LOWER)].flatten(-2)], -1)
    assert y.shape[-1] == ROT_UP_DIM + ROT_DOWN_DIM == 147
    feats, got = vq._pose(y)
    torch.testing.assert_close(got, rot, atol=1e-5, rtol=0)
    joints = vq.features_to_joints(feats)                                          # root integrated from 0
    raw_root = root * vq.feat_std[45:48] + vq.feat_mean[45:48]                     # (vx, y, vz) metres
    root_xz = torch.cumsum(raw_root[..., [0, 2]].double(), 1).float()
    world_root = torch.stack([root_xz[..., 0], raw_root[..., 1], root_xz[..., 1]], -1)
    torch.testing.assert_close(joints, sk.fk(rot) + world_root[:, :, None], atol=1e-5, rtol=0)


def test_mirror_and_turn_of_rotations_are_those_of_the_joints():
    g = torch.Generator().manual_seed(1)
    rot = sk.axis_angle_to_matrix(torch.randn(3, 24, 3, generator=g, dtype=torch.float64))
    mirrored_offsets = sk.OFFSETS[list(sk.MIRROR)] * np.array([-1.0, 1.0, 1.0])
    want = torch.as_tensor(sk.mirror_joints(sk.fk(rot).numpy()))
    torch.testing.assert_close(sk.fk(sk.mirror_rotations(rot), offsets=mirrored_offsets), want, atol=1e-12, rtol=0)
    angle = torch.tensor([0.3, -2.0, 5.0], dtype=torch.float64)
    turned = rot.clone()
    turned[:, 0] = sk.yaw_matrix(angle) @ rot[:, 0]
    want = W.rotate_raw(sk.fk(rot)[:, None], angle)[:, 0]
    torch.testing.assert_close(sk.fk(turned), want, atol=1e-12, rtol=0)


def test_augmentation_with_rotations_draws_as_augment_and_keeps_the_pose():
    g = torch.Generator().manual_seed(2)
    rot = sk.axis_angle_to_matrix(0.5 * torch.randn(6, 16, 24, 3, generator=g))
    joints = sk.fk(rot) + torch.tensor([0.0, 0.9, 0.0])
    raw = W.joints_to_raw(joints)
    plain = W.augment(raw, torch.Generator().manual_seed(7))
    raw2, rot2 = W.augment_with_rotations(raw, rot, torch.Generator().manual_seed(7))
    assert torch.equal(raw2, plain)
    # the augmented rotations pose the augmented joints: on SMPL's offsets where the window was
    # not mirrored, on the mirrored offsets where it was (SMPL's left and right differ by mm)
    flip = torch.rand(6, generator=torch.Generator().manual_seed(7)) < 0.5
    assert 0 < int(flip.sum()) < 6
    mirrored_offsets = sk.OFFSETS[list(sk.MIRROR)] * np.array([-1.0, 1.0, 1.0])
    rel = W.raw_to_joints(raw2) - W.raw_to_joints(raw2)[..., :1, :]
    for b in range(6):
        posed = sk.fk(rot2[b], offsets=mirrored_offsets if flip[b] else None)
        assert (posed - rel[b]).abs().max().item() < 1e-5


# ----------------------------------------------------------------------------- decoding

@pytest.mark.parametrize("two_codebooks", [True, False])
def test_every_decode_path_keeps_smpl_bone_lengths_with_random_weights(two_codebooks):
    vq = seeded_rig(two_codebooks)
    g = torch.Generator().manual_seed(4)
    k = vq.cfg.n_codes
    cu = torch.randint(k, (3, 10), generator=g)
    cd = torch.randint(k, (3, 10), generator=g) if two_codebooks else None
    assert_smpl_bones(vq.decode_joints(cu, cd))
    probs = [torch.randn(3, 10, k, generator=g).softmax(-1) for _ in vq.halves]
    assert_smpl_bones(vq.features_to_joints(vq.decode_soft(*(probs + [None] * (2 - len(probs))))))
    out = vq(torch.randn(2, 64, 72, generator=g))
    assert_smpl_bones(vq.features_to_joints(out.recon))
    state = vq.decoder_state(3)
    frames, state = vq.decode_step(state, cu[:, 0], None if cd is None else cd[:, 0])
    assert_smpl_bones(frames)


@pytest.mark.parametrize("two_codebooks", [True, False])
def test_streaming_decode_equals_full_causal_decode(two_codebooks):
    """As the joints model's test (tests/test_vqvae.py): the streaming step against the full
    causal decode, joints within 1e-5 m, and the rotations the step keeps equal the full decode's."""
    vq = seeded_rig(two_codebooks)
    g = torch.Generator().manual_seed(1)
    k = vq.cfg.n_codes
    cu = torch.randint(k, (3, 12), generator=g)
    cd = torch.randint(k, (3, 12), generator=g) if two_codebooks else None
    origin = torch.tensor([[0.0, 0.0], [1.5, -2.0], [-3.0, 0.25]])
    full = vq.decode_joints(cu, cd, origin)                                    # (3, 96, 24, 3)
    _, full_rot = vq.decode_pose(cu, cd)                                       # (3, 96, 24, 3, 3)
    state = vq.decoder_state(3, origin)
    chunks, rots = [], []
    for t in range(cu.shape[1]):
        frames, state = vq.decode_step(state, cu[:, t], None if cd is None else cd[:, t])
        chunks.append(frames)
        rots.append(state.rotations)
    assert (torch.cat(chunks, 1) - full).abs().max().item() < 1e-5
    assert (torch.cat(rots, 1) - full_rot).abs().max().item() < 1e-5
    # the beat guidance's batched candidates carry their own rotations through repeat/select
    cand = state.repeat(2)
    assert cand.rotations.shape == (6, 8, 24, 3, 3)
    assert torch.equal(cand.select(torch.tensor([5, 0])).rotations, state.rotations[[2, 0]])


def test_pose_switch_is_checked_and_old_configs_load_as_joints():
    with pytest.raises(MidgetError, match="vqvae.pose"):
        MotionVQVAE(dataclasses.replace(preset("tiny").vqvae, pose="quaternions"))
    cfg = dataclasses.replace(preset("tiny"), vqvae=rig_cfg(), ablation=AblationConfig(vqvae=False))
    with pytest.raises(MidgetError, match="needs the VQ-VAE"):
        build_vqvae(cfg)
    saved = preset("tiny").to_dict()
    for key in ("pose", "w_rot", "w_contact", "w_root"):
        del saved["vqvae"][key]
    old = load_config(ModelConfig, saved)
    assert (old.vqvae.pose, old.vqvae.w_contact, old.vqvae.w_root) == ("joints", 0.0, 0.0)
    vq = MotionVQVAE(old.vqvae)
    assert vq.up.decoder.conv_out.out_channels == 45 and vq.down.decoder.conv_out.out_channels == 27


# ----------------------------------------------------------------------------- contact

def _standing(frames: int) -> torch.Tensor:
    """Joints (frames, 24, 3) of the rest pose, toes on y = 0, standing still."""
    j = torch.as_tensor(sk.rest_pose(), dtype=torch.float64)
    j = j - torch.tensor([0.0, float(j[[10, 11], 1].min()), 0.0], dtype=torch.float64)
    return j.expand(frames, 24, 3).clone()


def test_contact_labels_of_a_planted_and_a_lifted_foot():
    """Left foot planted throughout; the right foot lifted 10 cm over frames 10..19 and sliding
    at 1.2 m/s (2 cm a frame) over frames 30..40, planted otherwise."""
    t = 50
    j = _standing(t)
    right = [5, 8, 11]                                        # right knee, ankle, toe
    j[10:20, right, 1] += 0.10
    j[30:41, right, 0] += 0.02 * torch.arange(11, dtype=torch.float64)[:, None]
    j[41:, right, 0] += 0.20
    labels = losses.foot_contact_labels(j[None])[0]           # (49, 4): L ankle, R ankle, L toe, R toe
    assert labels.shape == (t - 1, 4)
    assert labels[:, [0, 2]].eq(1).all()                      # the planted left foot
    want = torch.ones(t - 1)
    want[9:20] = 0                                            # steps 9->10 .. 19->20 touch a lifted frame
    want[30:40] = 0                                           # the sliding steps 30->31 .. 39->40
    assert torch.equal(labels[:, 1], want) and torch.equal(labels[:, 3], want)


def test_contact_loss_is_the_mean_speed_of_planted_feet():
    t = 21
    target = _standing(t)[None].float()
    labels = losses.foot_contact_labels(target)
    assert labels.eq(1).all()
    assert losses.foot_contact_loss(target, labels).item() < 1e-4
    pred = target.clone()
    pred[0, :, [7, 10], 0] += 0.01 * torch.arange(t, dtype=torch.float32)[:, None]   # left foot slides 0.6 m/s
    assert losses.foot_contact_loss(pred, labels).item() == pytest.approx(0.6 * 2 / 4, abs=1e-4)


def test_timing_loss_counts_the_frames_where_one_motion_pauses_and_the_other_moves():
    """The whole body moves 1 cm a frame and pauses for 4 steps: from frame 20 in one motion,
    from frame 30 in the other. Each has 4 still frames of 60 (mean speed 56/60 cm a frame), so
    a moving frame's dance-beat probability is exp(-(60/56) / 0.5) and a still one's 1; the two
    differ on 8 frames."""
    t = 60

    def pausing(start):
        step = torch.full((t - 1,), 0.01, dtype=torch.float64)
        step[start:start + 4] = 0.0
        x = torch.cat([torch.zeros(1, dtype=torch.float64), step.cumsum(0)])
        j = _standing(t)
        j[..., 0] += x[:, None]
        return j[None]

    a, b = pausing(20), pausing(30).requires_grad_(True)
    assert losses.timing_loss(a, a).item() == pytest.approx(0.0, abs=1e-12)
    want = 8 * (1 - math.exp(-(60 / 56) / losses.BEAT_SIGMA2)) ** 2 / t
    got = losses.timing_loss(b, a)
    assert got.item() == pytest.approx(want, rel=1e-5)
    got.backward()
    assert b.grad is not None and b.grad.abs().sum() > 0


# ----------------------------------------------------------------------------- training

def _smooth_motion(g: torch.Generator, frames: int) -> tuple[torch.Tensor, torch.Tensor]:
    """A moving body: local rotations (frames, 24, 3) axis-angle, and its joints. The joints
    pose slow sines; the rotations are their IK (no twist, identity leaves), so that the
    rotations are a function of the joints the encoder sees."""
    t = torch.arange(frames, dtype=torch.float64)[:, None, None] / 60
    amp, freq, phase = (1.0 * torch.rand(1, 24, 3, generator=g, dtype=torch.float64),
                        0.5 + 2 * torch.rand(1, 24, 3, generator=g, dtype=torch.float64),
                        6 * torch.rand(1, 24, 3, generator=g, dtype=torch.float64))
    aa = amp * torch.sin(2 * math.pi * freq * t + phase)                         # (frames, 24, 3)
    trans = torch.cat([0.1 * t[:, 0], 0.9 + 0.05 * torch.sin(5 * t[:, 0]), 0.05 * t[:, 0]], -1)
    joints = sk.fk(sk.axis_angle_to_matrix(aa), trans)
    rot, _ = sk.ik(joints)
    return sk.matrix_to_axis_angle(rot).float(), joints.float()


def test_tiny_training_decreases_the_loss_and_the_rotation_error():
    g = torch.Generator().manual_seed(0)
    motions = [_smooth_motion(g, 192) for _ in range(2)]
    windows = W.MotionWindows.from_joints([m[1].numpy() for m in motions], ["a", "b"], 64, 8)
    windows.rotations = [m[0] for m in motions]
    torch.manual_seed(0)
    vq = MotionVQVAE(rig_cfg(w_contact=0.1))
    vq.set_normalisation(windows.stats(augmented=True))
    opt = torch.optim.Adam(vq.parameters(), lr=3e-3)
    gen = torch.Generator().manual_seed(0)
    history = []
    vq.train()
    for _ in range(80):
        x, rot = windows.sample_with_rotations(8, gen, vq.normalisation, augmentation=False)
        loss, parts = vq.loss(vq(x), x, rot)
        opt.zero_grad()
        loss.backward()
        opt.step()
        history.append({k: float(v) for k, v in dict(parts, loss=loss.detach()).items()})
    first = {k: np.mean([h[k] for h in history[:5]]) for k in history[0]}
    last = {k: np.mean([h[k] for h in history[-5:]]) for k in history[0]}
    print({k: f"{first[k]:.3f} -> {last[k]:.3f}" for k in first})
    assert {"rot", "contact", "pos"} <= set(first)
    assert last["loss"] < 0.75 * first["loss"]
    assert last["rot"] < 0.9 * first["rot"]


# ----------------------------------------------------------------------------- bundles and generation

def rig_bundle(seed: int = 0) -> Bundle:
    cfg = preset("tiny")
    d = feature_dim(cfg.features)
    cfg = dataclasses.replace(cfg, vqvae=rig_cfg(), music=dataclasses.replace(cfg.music, in_dim=d))
    torch.manual_seed(seed)
    vq, music, gpt = build_models(cfg)
    with torch.no_grad():
        vq.train()(torch.randn(8, 64, 72))
    stats = {"feat_mean": torch.zeros(d), "feat_std": torch.ones(d) * 3}
    return Bundle(cfg, vq, music, gpt, stats).eval()


@pytest.mark.parametrize("guide", [0, 4])
def test_rotations_bundle_saves_loads_strict_and_generates_a_rigid_dance(tmp_path, guide):
    bundle = rig_bundle()
    save_bundle(bundle, tmp_path / "b")
    loaded = load_bundle(tmp_path / "b")
    assert loaded.cfg == bundle.cfg and loaded.cfg.vqvae.pose == "rotations"
    audio, sr = click_track(120, 3.0, 44100)[0], 44100
    motion = generate(loaded, audio, sr, options=GenerationOptions(beat_guide=guide))
    np.testing.assert_array_equal(motion.joints, generate(bundle, audio, sr, options=GenerationOptions(beat_guide=guide)).joints)
    assert_smpl_bones(torch.as_tensor(motion.joints))
    session = DanceSession(loaded, GenerationOptions(dancers=2, beat_guide=guide))
    chunks = session.push(audio, sr) + session.flush()
    for c in chunks:
        assert c.rotations.shape == (2, 8, 24, 3, 3)
        root = torch.as_tensor(c.joints[:, :, 0])                              # (2, 8, 3)
        posed = sk.fk(torch.as_tensor(c.rotations), root)
        assert (posed - torch.as_tensor(c.joints)).abs().max().item() < 1e-5


def test_joints_bundle_chunks_have_no_rotations():
    from conftest import tiny_bundle

    audio, sr = click_track(120, 1.0, 44100)[0], 44100
    session = DanceSession(tiny_bundle(), GenerationOptions(beat_guide=0))
    chunks = session.push(audio, sr)
    assert chunks and all(c.rotations is None for c in chunks)


def test_exports_write_the_models_own_rotations(tmp_path):
    """A rigged dance leaves generation with its rotations, and .bvh, .pkl and .npz carry
    those (leaf rotations and twist included), not IK's: every file is the shown pose."""
    from midget.data import bvh
    from midget.export import load_motion, save_motion

    audio, sr = click_track(120, 2.0, 44100)[0], 44100
    motion = generate(rig_bundle(), audio, sr, options=GenerationOptions(dancers=2, beat_guide=0))
    assert motion.rotations.shape == motion.joints.shape[:-1] + (3, 3)            # (2, T, 24, 3, 3)
    one = motion.dancer(1)
    assert one.rotations.shape == (one.frames, 24, 3, 3) and np.array_equal(one.joints, motion.joints[1])
    head = sk.JOINT_NAMES.index("head")                                             # a leaf: IK gives it none
    assert np.abs(one.rotations[:, head] - np.eye(3)).max() > 1e-3

    b = bvh.read_bvh(save_motion(tmp_path / "d.bvh", one))
    np.testing.assert_allclose(bvh.smpl_joints(b), one.joints, atol=1e-4)           # the shown pose, 0.1 mm
    ik = bvh.read_bvh(save_motion(tmp_path / "ik.bvh", dataclasses.replace(one, rotations=None)))
    euler = lambda f, j: f.motion[:, 3:].reshape(len(f.motion), 24, 3)[:, f.index(bvh.SMPL_BVH_NAMES[j])]
    assert np.abs(euler(b, head) - euler(ik, head)).max() > 0.1                     # degrees: not IK's head

    again = load_motion(save_motion(tmp_path / "d.npz", one))
    np.testing.assert_array_equal(again.rotations, one.rotations)
    pkl = load_motion(save_motion(tmp_path / "d.pkl", one))
    np.testing.assert_allclose(pkl.joints, one.joints, atol=1e-4)
