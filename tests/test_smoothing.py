"""PoseSmoother (midget/smoothing.py): known answers for steps of the root and of a rotation,
rigid bones, chunking does not matter, off is bit for bit, and in the session it changes
what is shown but not the model's codes."""

import numpy as np
import pytest

from conftest import tiny_bundle
from midget import skeleton as sk
from midget.errors import MidgetError
from midget.skeleton import axis_angle_to_matrix_np
from midget.smoothing import PoseSmoother, _log
from midget.options import GenerationOptions


def _pose(frames: int, angle=0.0, root=(0.0, 0.9, 0.0)):
    """(1, F, 24, 3) joints and (1, F, 24, 3, 3) rotations: the rest pose with the left knee
    (joint 4) bent by `angle` (one value or one per frame) about x, the root at `root`."""
    angle = np.broadcast_to(np.asarray(angle, float), (frames,))
    aa = np.zeros((frames, 24, 3))
    aa[:, 4, 0] = angle
    rot = sk.axis_angle_to_matrix(sk._t(aa)).numpy()
    roots = np.tile(np.asarray(root, float), (frames, 1))
    return sk.fk_np(rot, roots)[None], rot[None]


def test_log_inverts_the_rotation():
    rng = np.random.default_rng(0)
    w = rng.normal(size=(200, 3))
    w *= (rng.uniform(0, 3.0, 200) / np.linalg.norm(w, axis=-1))[:, None]   # angles 0..3 rad
    w[:3] = [[0, 0, 0], [1e-9, 0, 0], [0, 2e-7, 0]]
    m = axis_angle_to_matrix_np(w)
    assert np.allclose(m @ np.swapaxes(m, -1, -2), np.eye(3), atol=1e-12)
    assert np.allclose(_log(m), w, atol=1e-9)
    ref = sk.axis_angle_to_matrix(sk._t(w)).numpy()
    assert np.allclose(m, ref, atol=1e-12)


def test_a_step_of_the_root_is_followed_as_one_minus_s_to_the_k():
    s = 0.5
    j0, r0 = _pose(1, root=(0.0, 0.9, 0.0))
    j1, r1 = _pose(6, root=(0.3, 0.9, 0.0))
    sm = PoseSmoother(1, s)
    out0, _ = sm(j0, r0)
    assert np.allclose(out0, j0, atol=1e-6)                      # the first frame passes
    out, rot = sm(j1, r1)
    x = out[0, :, 0, 0]
    assert np.allclose(x, 0.3 * (1 - s ** np.arange(1, 7)), atol=1e-6)
    assert np.allclose(rot, r1, atol=1e-7)                       # no rotation changed


def test_a_step_of_a_rotation_moves_along_the_arc():
    s = 0.75
    sm = PoseSmoother(1, s)
    sm(*_pose(1, angle=0.0))
    out, rot = sm(*_pose(5, angle=1.2))
    w = _log(rot[0, :, 4].astype(np.float64))                  # (5, 3) the knee's smoothed rotation
    want = 1.2 * (1 - s ** np.arange(1, 6))
    assert np.allclose(w[:, 0], want, atol=1e-5) and np.allclose(w[:, 1:], 0, atol=1e-6)
    other = np.delete(np.arange(24), 4)
    assert np.allclose(rot[0][:, other], np.eye(3), atol=1e-7)
    # bones keep SMPL's lengths: the joints are the FK of the smoothed rotations
    assert np.allclose(out[0], sk.fk_np(rot[0], out[0, :, 0]), atol=1e-6)
    bones = np.linalg.norm(out[0][:, 1:] - out[0][:, sk.PARENTS[1:]], axis=-1)
    assert np.allclose(bones, np.linalg.norm(sk.OFFSETS[1:], axis=-1), atol=1e-6)


def test_chunking_does_not_matter_and_zero_is_bit_for_bit():
    rng = np.random.default_rng(1)
    joints, rot = _pose(40, angle=np.cumsum(rng.normal(0, 0.2, 40)), root=(0, 0.9, 0))
    joints = joints + np.cumsum(rng.normal(0, 0.01, (1, 40, 1, 3)), axis=1)   # the root wanders
    whole = PoseSmoother(1, 0.5)(joints, rot)
    sm = PoseSmoother(1, 0.5)
    parts = [sm(joints[:, i:i + 8], rot[:, i:i + 8]) for i in range(0, 40, 8)]
    assert np.array_equal(np.concatenate([p[0] for p in parts], 1), whole[0])
    assert np.array_equal(np.concatenate([p[1] for p in parts], 1), whole[1])
    off_j, off_r = PoseSmoother(1, 0.0)(joints, rot)
    assert off_j is joints and off_r is rot
    # third differences shrink: the point of it
    third = lambda j: np.abs(np.diff(j, 3, axis=1)).mean()  # noqa: E731
    assert third(whole[0]) < 0.6 * third(joints)


def test_joints_models_get_the_average_on_positions():
    j = np.zeros((2, 3, 24, 3), np.float32)
    j[:, 1:] = 1.0
    out, rot = PoseSmoother(2, 0.25)(j, None)
    assert rot is None and np.allclose(out[:, :, 5, 2], [[0, 0.75, 0.9375]] * 2)


def test_bad_input_is_refused():
    with pytest.raises(MidgetError, match="smoothing must be at least 0 and below 1, got 1.0"):
        PoseSmoother(1, 1.0)
    sm = PoseSmoother(2, 0.5)
    with pytest.raises(MidgetError, match=r"joints of shape \(1, 8, 24, 3\), expected \(2, F, 24, 3\)"):
        sm(np.zeros((1, 8, 24, 3)))
    sm(np.zeros((2, 8, 24, 3)))
    with pytest.raises(MidgetError, match="got rotations after joints"):
        sm(np.zeros((2, 8, 24, 3)), np.broadcast_to(np.eye(3), (2, 8, 24, 3, 3)))


def test_session_smooths_what_it_shows_and_keeps_its_codes():
    from midget.audio.signals import click_track
    from midget.generate import generate

    b = tiny_bundle()
    sr = 30720
    audio, _ = click_track(120, 4.0, sr)
    raw = generate(b, audio, sr, options=GenerationOptions(seed=0, foot_lock=False, smooth=0.0))
    smooth = generate(b, audio, sr, options=GenerationOptions(seed=0, foot_lock=False, smooth=0.5))
    assert np.array_equal(raw.codes_up, smooth.codes_up) and np.array_equal(raw.codes_down, smooth.codes_down)
    assert not np.array_equal(raw.joints, smooth.joints)
    manual = PoseSmoother(1, 0.5)(raw.joints[None], None if raw.rotations is None else raw.rotations[None])[0][0]
    assert np.allclose(smooth.joints, manual, atol=1e-6)
    jit = lambda j: np.linalg.norm(np.diff(j, 3, axis=0), axis=-1).mean()  # noqa: E731
    assert jit(smooth.joints) < jit(raw.joints)


def test_generate_and_render_commands_take_smooth(tmp_path, capsys):
    import soundfile as sf

    from app.cli import main
    from midget.audio.signals import click_track
    from midget.bundle import save_bundle
    from midget.generate import generate

    b = tiny_bundle()
    save_bundle(b, tmp_path / "bundle")
    sr = 30720
    audio, _ = click_track(120, 3.0, sr)
    sf.write(tmp_path / "song.wav", audio, sr, subtype="FLOAT")
    out = tmp_path / "d.npz"
    assert main(["generate", str(tmp_path / "song.wav"), "-o", str(out), "--bundle", str(tmp_path / "bundle"),
                 "--smooth", "0.6"]) == 0
    with np.load(out) as z:
        np.testing.assert_allclose(z["joints"], generate(b, audio, sr, options=GenerationOptions(smooth=0.6)).joints, atol=1e-6)
    capsys.readouterr()
    for bad in ("1", "-0.1"):
        assert main(["render", str(tmp_path / "song.wav"), "-o", str(tmp_path / "v.mp4"), "--bundle",
                     str(tmp_path / "bundle"), "--smooth", bad]) == 2
        err = capsys.readouterr().err.strip()
        assert f"--smooth must be at least 0 and below 1, got {float(bad):g}" in err and "\n" not in err
