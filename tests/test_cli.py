import subprocess
import sys

import numpy as np
import pytest

from app.cli import main
from midget import __version__
from midget.export import load_motion


def test_version_and_module_entry_point():
    out = subprocess.run([sys.executable, "-m", "midget", "--version"], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.strip() == f"midget-live {__version__}"


def test_help_lists_commands(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    assert "convert" in capsys.readouterr().out


def test_convert_real_pkl_to_bvh_and_back(tmp_path, data_dir, capsys):
    src = data_dir / "sample_smpl_motion.pkl"
    assert main(["convert", str(src), str(tmp_path / "a.bvh")]) == 0
    assert main(["convert", str(tmp_path / "a.bvh"), str(tmp_path / "b.pkl")]) == 0
    assert main(["convert", str(tmp_path / "b.pkl"), str(tmp_path / "c.npz")]) == 0
    orig = load_motion(src)
    for f in ("a.bvh", "b.pkl", "c.npz"):
        m = load_motion(tmp_path / f)
        assert m.fps == 60
        np.testing.assert_allclose(m.joints, orig.joints, atol=1e-4)
    assert "127 frames at 60 fps" in capsys.readouterr().out


def test_convert_resamples(tmp_path, data_dir):
    assert main(["convert", str(data_dir / "sample_smpl_motion.pkl"), str(tmp_path / "a.npz"), "--fps", "30"]) == 0
    m = load_motion(tmp_path / "a.npz")
    assert m.fps == 30 and m.frames == 64
    np.testing.assert_allclose(m.joints[1], load_motion(data_dir / "sample_smpl_motion.pkl").joints[2], atol=1e-6)


def test_convert_cmu_bvh_retargets(tmp_path, data_dir):
    assert main(["convert", str(data_dir / "bvh" / "cmu_60_01_salsa_lead.bvh"), str(tmp_path / "s.npz"), "--fps", "60"]) == 0
    assert load_motion(tmp_path / "s.npz").joints.shape == (1121, 24, 3)


@pytest.mark.parametrize("args,match", [
    (["convert", "missing.pkl", "out.bvh"], "missing.pkl: no such file"),
    (["convert", "{data}/README.md", "out.bvh"], "unknown motion format '.md'"),
    (["convert", "{data}/sample_smpl_motion.pkl", "/no/such/dir/x.bvh"], "/no/such/dir: output directory does not exist"),
    (["convert", "{data}/sample_smpl_motion.pkl", "x.bvh", "--fps", "-5"], "--fps must be positive"),
])
def test_bad_input_is_one_line_exit_2(args, match, data_dir, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main([a.replace("{data}", str(data_dir)) for a in args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("midget: error:") and match in err[-1]
    assert not (tmp_path / "out.bvh").exists()
