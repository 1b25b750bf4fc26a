"""Bad input, case by case: a clear one-line error or a documented recovery.

Every refusal is checked where a user meets it, through the command line (`main`),
with file-descriptor-level capture so native libraries printing to stderr count too:
exit code 2, exactly one line, `midget: error:` naming the file and the problem, no
traceback, and no output file left behind. Recoveries (odd rates, channel counts and
sample formats, DC offset, clipping, silence) are checked against known answers.
"""

from __future__ import annotations

import json
import os
import pickle
import re
import shutil
import struct
import subprocess
import warnings

import numpy as np
import pytest
import soundfile as sf
import torch
from safetensors.torch import load_file, save_file

from app.audio_input import FileSource, open_source
from app.cli import main
from conftest import tiny_bundle
from midget.audio.features import BEAT_FLAG, MusicFrontend, bpm_of, column
from midget.audio.io import AudioStream, load_audio
from midget.audio.signals import click_track
from midget.bundle import load_bundle, save_bundle, sha256
from midget.data import aistpp
from midget.errors import MidgetError
from midget.export import load_motion

SR = 44100


pytestmark = pytest.mark.usefixtures("one_torch_thread")  # conftest: the live engine runs one thread


@pytest.fixture(scope="module")
def bundle_dir(tmp_path_factory):
    return save_bundle(tiny_bundle(), tmp_path_factory.mktemp("bundle") / "tiny")


def cli_error(capfd, *args) -> str:
    """Run the CLI; it must fail with exit code 2 and print exactly one line: return it."""
    try:
        code = main([str(a) for a in args])
    except SystemExit as exc:        # argparse's errors exit from parse_args
        code = exc.code
    out, err = capfd.readouterr()
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2, (code, out, err)
    assert len(lines) == 1, err
    assert lines[0].startswith("midget: error: ") and "Traceback" not in err + out
    return lines[0]


def tone(seconds=1.0, sr=SR, amp=0.5):
    return (amp * np.sin(2 * np.pi * 440 * np.arange(int(seconds * sr)) / sr)).astype(np.float32)


def leftovers(directory) -> list[str]:
    return sorted(p.name for p in directory.iterdir() if p.name != "in")


# ----------------------------------------------------------------------------- bad audio

def _wav_with_tag(path, tag: int) -> None:
    """A WAV whose fmt chunk names codec `tag` (with 4000 bytes of data)."""
    fmt = struct.pack("<HHIIHHH", tag, 1, SR, 16000, 1, 0, 0)
    body = b"WAVE" + b"fmt " + struct.pack("<I", len(fmt)) + fmt + b"data" + struct.pack("<I", 4000) + bytes(4000)
    path.write_bytes(b"RIFF" + struct.pack("<I", len(body)) + body)


def _cut(path, ext, fraction=0.5) -> None:
    sf.write(path.with_suffix(".full" + ext), np.random.default_rng(0).standard_normal(2 * SR) * 0.2, SR)
    data = path.with_suffix(".full" + ext).read_bytes()
    path.with_suffix(".full" + ext).unlink()
    path.write_bytes(data[:int(len(data) * fraction)])


def _nan(path, value) -> None:
    x = tone()
    x[100:103] = value
    sf.write(path, x, SR, subtype="FLOAT")


BAD_AUDIO = {
    "missing": (".wav", lambda p: None, "no such file"),
    "directory": (".wav", lambda p: p.mkdir(), "is a directory, not an audio file"),
    "empty": (".wav", lambda p: p.write_bytes(b""), r"empty file \(0 bytes\)"),
    "zero-length": (".wav", lambda p: sf.write(p, np.zeros(0, np.float32), SR), "no audio samples"),
    "truncated wav": (".wav", lambda p: _cut(p, ".wav"), "truncated: the header declares 88200 frames"),
    "truncated mp3": (".mp3", lambda p: _cut(p, ".mp3"), "truncated: the header declares"),
    "truncated flac": (".flac", lambda p: _cut(p, ".flac", 0.3), "truncated or corrupt audio"),
    "corrupt header": (".wav", lambda p: p.write_bytes(b"RIFF\x10\x00\x00\x00WAVEjunk" + bytes(64)),
                       "corrupt or unreadable audio"),
    "text named .wav": (".wav", lambda p: p.write_text("not audio at all " * 20),
                        r"corrupt or unreadable audio \(Format not recognised\)"),
    "text named .mp3": (".mp3", lambda p: p.write_text("not audio at all " * 20),
                        r"corrupt or unreadable audio \(no decodable audio stream\)"),
    "m4a named .wav": (".wav", lambda p: p.write_bytes(b"\x00\x00\x00\x20ftypM4A " + bytes(200)),
                       "unsupported audio format: the file is MP4/M4A"),
    "m4a": (".m4a", lambda p: p.write_bytes(b"\x00\x00\x00\x20ftypM4A " + bytes(200)),
            r"unsupported audio format '.m4a' \(MP4/M4A"),
    "mp3 inside wav": (".wav", lambda p: _wav_with_tag(p, 0x0055),
                       r"unsupported codec in a WAV file: format tag 0x0055 \(MPEG Layer 3\)"),
    "wma inside wav": (".wav", lambda p: _wav_with_tag(p, 0x0161), "format tag 0x0161 .Windows Media Audio"),
    "NaN samples": (".wav", lambda p: _nan(p, np.nan), "3 non-finite samples"),
    "Inf samples": (".wav", lambda p: _nan(p, np.inf), "3 non-finite samples"),
}


@pytest.mark.parametrize("case", list(BAD_AUDIO))
def test_bad_audio_is_one_line_and_leaves_nothing(case, bundle_dir, tmp_path, capfd):
    ext, make, match = BAD_AUDIO[case]
    song = tmp_path / f"in{ext}"
    make(song)
    out = tmp_path / "out" / "dance.npz"
    out.parent.mkdir()
    line = cli_error(capfd, "generate", song, "-o", out, "--bundle", bundle_dir)
    assert line.startswith(f"midget: error: {song}: ")
    assert re.search(match, line), line
    assert leftovers(out.parent) == []
    # the streaming file source (live --input, record) refuses it the same way up front,
    # except the cases only a full read can see, which it meets as it plays
    late = case in ("truncated mp3", "truncated flac", "NaN samples", "Inf samples")
    if not late:
        with pytest.raises(MidgetError, match=match):
            open_source(str(song))


def test_record_refuses_bad_audio_before_creating_the_session(bundle_dir, tmp_path, capfd):
    song = tmp_path / "in.wav"
    _wav_with_tag(song, 0x0055)
    line = cli_error(capfd, "record", song, "--out", tmp_path / "session", "--bundle", bundle_dir)
    assert "format tag 0x0055" in line and not (tmp_path / "session").exists()
    line = cli_error(capfd, "live", "--input", tmp_path / "nope.wav", "--bundle", bundle_dir)
    assert line == f"midget: error: {tmp_path / 'nope.wav'}: no such file"


def test_a_live_file_cut_short_plays_what_is_there(tmp_path):
    """Live (`FileSource`, non-strict): a compressed file shorter than its header promises
    ends where its data ends, with a note, instead of refusing the show."""
    song = tmp_path / "cut.mp3"
    _cut(song, ".mp3")
    src = FileSource(song, blocksize=4096)
    got = 0
    while not src.finished:
        got += len(src.read_virtual())
    assert 0.8 * SR < got < 1.2 * SR and "truncated" in src.warning
    with pytest.raises(MidgetError, match="truncated"):
        load_audio(song)


# ----------------------------------------------------------------------------- odd but valid audio

GOOD_AUDIO = {
    "8 kHz mono": (".wav", 8000, 1, "PCM_16"),
    "192 kHz 6-channel": (".wav", 192000, 6, "PCM_24"),
    "int8 (AIFF)": (".aiff", SR, 1, "PCM_S8"),
    "uint8": (".wav", SR, 2, "PCM_U8"),
    "int32": (".wav", SR, 1, "PCM_32"),
    "float64": (".wav", SR, 2, "DOUBLE"),
    "WAV named .mp3": (".mp3", SR, 1, "PCM_16"),
}


@pytest.mark.parametrize("case", list(GOOD_AUDIO))
def test_odd_formats_dance(case, bundle_dir, tmp_path, capfd):
    ext, sr, channels, subtype = GOOD_AUDIO[case]
    x = click_track(120, 1.0, sr)[0] * 0.5
    song = tmp_path / f"in{ext}"
    sf.write(song, np.repeat(x[:, None], channels, 1), sr, subtype=subtype,
             format="WAV" if ext == ".mp3" else None)
    y, got_sr = load_audio(song)
    assert got_sr == sr and len(y) == len(x)
    tol = {"PCM_S8": 1 / 64, "PCM_U8": 1 / 64, "PCM_16": 1e-4}.get(subtype, 1e-6)
    np.testing.assert_allclose(y, x, atol=tol)                      # channels averaged, scaled
    out = tmp_path / "dance.npz"
    assert main(["generate", str(song), "-o", str(out), "--bundle", str(bundle_dir)]) == 0
    m = load_motion(out)
    assert m.joints.shape == (60, 24, 3) and np.isfinite(m.joints).all()


def test_streaming_a_file_equals_loading_it(tmp_path):
    """FileSource (live and record) delivers exactly load_audio's samples, block by block."""
    x = np.random.default_rng(1).standard_normal((3 * SR, 2)).astype(np.float32) * 0.3
    for ext in (".wav", ".flac", ".mp3"):
        path = tmp_path / f"s{ext}"
        sf.write(path, x, SR)
        src = FileSource(path, blocksize=1000)
        got = []
        while not src.finished:
            got.append(src.read_virtual())
        whole, _ = load_audio(path)
        np.testing.assert_array_equal(np.concatenate(got), whole)
        assert src.ring.written == len(whole) and src.pos == len(whole)


def test_dc_offset_is_removed_before_the_features(tmp_path):
    """A constant offset (a bad preamp) must not change what the dancer hears: half a
    second after the start (the DC blocker's step response), the spectral features, the
    level and the beat flags equal the clean signal's. (A -60 dB noise floor stands in
    for a real input: on exact digital zeros the log-energy features would magnify the
    float rounding of the removed offset. The onset strength and the 5 s tempogram
    remember the step at the start for a few seconds and are not compared.)"""
    x = click_track(120, 3.0, SR)[0] * 0.4
    x = x + np.random.default_rng(0).standard_normal(len(x)).astype(np.float32) * 1e-3
    path = tmp_path / "dc.wav"
    sf.write(path, x + 0.5, SR, subtype="FLOAT")
    fe = MusicFrontend()
    clean = fe.extract(x, SR)
    fe.reset()
    offset = fe.extract(path)
    names = fe.names
    keep = [i for i, n in enumerate(names) if n.split("_")[0] in ("mel", "mfcc", "dmfcc", "chroma")
            or n in ("rms_db", "onset", BEAT_FLAG)]
    assert len(keep) > 60 and np.isfinite(offset).all()
    np.testing.assert_allclose(offset[30:-1, keep], clean[30:-1, keep], atol=1e-3)


def test_full_scale_clipping_keeps_the_beat(tmp_path):
    """A click track driven 4x into full-scale clipping (16-bit file) is still 120 BPM."""
    x = np.clip(click_track(120, 10.0, SR)[0] * 4.0, -1.0, 1.0)
    path = tmp_path / "hot.wav"
    sf.write(path, x, SR, subtype="PCM_16")
    y, _ = load_audio(path)
    assert np.abs(y).max() >= 0.9999
    feats = MusicFrontend().extract(path)
    assert float(bpm_of(feats[-1, column(None, "tempo")])) == pytest.approx(120, rel=0.03)


@pytest.mark.slow
def test_a_minute_of_silence_dances_without_beats(bundle_dir, tmp_path):
    """Silence: no beat flags at all, finite poses for every frame (the 10-minute case is
    the same stream, longer; its figures are in the project notes, measured by hand)."""
    path = tmp_path / "silence.wav"
    sf.write(path, np.zeros(60 * 8000, np.int16), 8000, subtype="PCM_16")
    feats = MusicFrontend().extract(path)
    assert feats[:, column(None, BEAT_FLAG)].sum() == 0 and np.isfinite(feats).all()
    out = tmp_path / "d.npz"
    assert main(["generate", str(path), "-o", str(out), "--bundle", str(bundle_dir)]) == 0
    m = load_motion(out)
    assert m.joints.shape == (3600, 24, 3) and np.isfinite(m.joints).all()


# ----------------------------------------------------------------------------- models

def _rewrite_weights(d, edit) -> None:
    """Change the weights with `edit(tensors)` and re-sign them (so only the change is wrong)."""
    w = d / "model.safetensors"
    tensors = load_file(str(w))
    edit(tensors)
    save_file(tensors, str(w))
    meta = json.loads((d / "bundle.json").read_text())
    meta["sha256"] = sha256(w)
    (d / "bundle.json").write_text(json.dumps(meta))


def _small_config(d) -> None:
    from app.bench_live import random_bundle
    other = save_bundle(random_bundle("small"), d.parent / "small")
    meta = json.loads((d / "bundle.json").read_text())
    meta["config"] = json.loads((other / "bundle.json").read_text())["config"]
    (d / "bundle.json").write_text(json.dumps(meta))


class Evil:
    """Unpickling this creates a file: proof that a pickle was executed."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


BAD_MODELS = {
    "missing bundle": (lambda d: shutil.rmtree(d), "no bundle named or at"),
    "missing weights": (lambda d: (d / "model.safetensors").unlink(), "model.safetensors: missing weights file"),
    "truncated safetensors": (lambda d: (d / "model.safetensors").write_bytes(
        (lambda b: b[:len(b) // 2])((d / "model.safetensors").read_bytes())),
        r"not a safetensors file \(truncated: \d+ bytes, its header describes \d+\)"),
    "cut inside the header": (lambda d: (d / "model.safetensors").write_bytes(
        (d / "model.safetensors").read_bytes()[:100]), "truncated: the header alone needs"),
    "checksum mismatch": (lambda d: (d / "model.safetensors").write_bytes(
        (lambda b: b[:-1] + bytes([b[-1] ^ 1]))((d / "model.safetensors").read_bytes())), "checksum mismatch"),
    "wrong tensor shape": (lambda d: _rewrite_weights(d, lambda t: t.update({"gpt.head_up.weight": torch.zeros(3, 3)})),
                           r"gpt: tensor 'head_up.weight' has shape \(3, 3\), the model expects \(32, 32\)"),
    "config of another preset": (_small_config, r"\(config: preset 'small'\): vqvae: missing tensor"),
    "unknown config field": (lambda d: (d / "bundle.json").write_text(json.dumps(
        (lambda m: (m["config"]["gpt"].update(n_heads=4), m)[1])(json.loads((d / "bundle.json").read_text())))),
        r"bundle.json: config.gpt: unknown field 'n_heads'"),
    "unbuildable config": (lambda d: (d / "bundle.json").write_text(json.dumps(
        (lambda m: (m["config"]["gpt"].update(n_head="four"), m)[1])(json.loads((d / "bundle.json").read_text())))),
        "bundle.json: the config does not describe a buildable model"),
    "NaN weights": (lambda d: _rewrite_weights(d, lambda t: t[sorted(k for k in t if k.startswith("gpt."))[0]]
                                               .fill_(float("nan"))), "holds NaN or Inf values"),
    "no feature statistics": (lambda d: _rewrite_weights(d, lambda t: t.pop("stats.feat_std")),
                              r"missing tensor 'stats.feat_std'"),
    "torch.save archive": (lambda d: torch.save({"w": torch.zeros(2)}, d / "model.safetensors"),
                           "is a pickle/zip archive, not safetensors; refusing to load it"),
}


@pytest.mark.parametrize("case", list(BAD_MODELS))
def test_bad_model_is_one_line(case, bundle_dir, tmp_path, capfd):
    d = tmp_path / "b"
    shutil.copytree(bundle_dir, d)
    make, match = BAD_MODELS[case]
    make(d)
    song = tmp_path / "in.wav"
    sf.write(song, tone(), SR)
    out = tmp_path / "dance.npz"
    line = cli_error(capfd, "generate", song, "-o", out, "--bundle", d)
    assert re.search(match, line), line
    assert not out.exists()


@pytest.mark.parametrize("protocol", [0, 2, 4])
def test_pickle_renamed_to_safetensors_is_refused_never_run(protocol, bundle_dir, tmp_path, capfd):
    d = tmp_path / "b"
    shutil.copytree(bundle_dir, d)
    proof = tmp_path / "executed"
    (d / "model.safetensors").write_bytes(pickle.dumps(Evil(proof), protocol=protocol))
    for verify in (True, False):  # refused before the checksum, too
        with pytest.raises(MidgetError, match="is a pickle/zip archive, not safetensors; refusing"):
            load_bundle(d, verify=verify)
    assert not proof.exists()


@pytest.mark.parametrize("low_byte", [0x80, 0x28])
def test_a_real_bundle_is_never_mistaken_for_a_pickle(low_byte, bundle_dir, tmp_path):
    """Regression: the first byte of a safetensors file is the low byte of its header
    length; a header of 128 (0x80, pickle's PROTO) or 40 ('(') bytes mod 256 used to be
    refused as a pickle. Metadata pads the header to such a length (headers are padded
    to 8 bytes, so these are the reachable pickle-like first bytes)."""
    from safetensors.torch import save

    d = tmp_path / "b"
    shutil.copytree(bundle_dir, d)
    w = d / "model.safetensors"
    tensors = load_file(str(w))
    data = next(b for b in (save(tensors, metadata={"pad": "x" * pad}) for pad in range(0, 264, 8))
                if b[0] == low_byte)
    w.write_bytes(data)
    meta = json.loads((d / "bundle.json").read_text())
    meta["sha256"] = sha256(w)
    (d / "bundle.json").write_text(json.dumps(meta))
    assert load_bundle(d).cfg.preset == "tiny"


# ----------------------------------------------------------------------------- data

NAME = "gBR_sBM_cAll_d04_mBR0_ch01"
OTHER = "gPO_sFM_cAll_d10_mPO3_ch05"


@pytest.fixture
def dataset(tmp_path, data_dir):
    root = tmp_path / "aist"
    for sub in ("motions", "wavs", "splits"):
        (root / sub).mkdir(parents=True)
    shutil.copy(data_dir / "sample_smpl_motion.pkl", root / "motions" / f"{NAME}.pkl")
    shutil.copy(data_dir / "sample_smpl_motion.pkl", root / "motions" / f"{OTHER}.pkl")
    sf.write(root / "wavs" / "mBR0.wav", click_track(120, 3.0, 16000)[0], 16000)
    (root / "splits" / "crossmodal_train.txt").write_text(f"{NAME}\n{OTHER}\n")
    return root


def test_dataset_with_missing_music(dataset):
    ds = aistpp.AISTDataset(dataset)
    assert ds.music_path(NAME) is not None and ds.music_path(OTHER) is None
    with pytest.raises(MidgetError, match=r"wavs/mPO3.wav: music for gPO_sFM_cAll_d10_mPO3_ch05 not found"):
        ds.split("train", require_music=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")                           # the sample has no smpl_scaling
        got = ds.split("train", skip_missing_music=True)          # the documented recovery
    assert [s.name for s in got] == [NAME] and ds.skipped == 1
    shutil.rmtree(dataset / "wavs")                               # no music folder at all
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert ds.split("train", skip_missing_music=True) == [] and ds.skipped == 2


@pytest.mark.parametrize("content,match", [
    (b"", "empty file"),
    (pickle.dumps({"smpl_poses": np.zeros((0, 72)), "smpl_trans": np.zeros((0, 3))}), "no frames"),
    (pickle.dumps({"smpl_poses": np.where(np.arange(72 * 5).reshape(5, 72) == 77, np.nan, 0.0),
                   "smpl_trans": np.zeros((5, 3))}), r"NaN or Inf in smpl_poses/smpl_trans"),
    (pickle.dumps({"smpl_poses": np.zeros((5, 72)), "smpl_trans": np.full((5, 3), np.inf)}), "NaN or Inf"),
])
def test_broken_motion_files_name_the_file(dataset, content, match):
    (dataset / "motions" / f"{OTHER}.pkl").write_bytes(content)
    ds = aistpp.AISTDataset(dataset)
    with pytest.raises(MidgetError, match=f"{OTHER}.pkl: {match}"):
        ds.split("train")


def test_unknown_split_names(dataset, tmp_path, capfd):
    ds = aistpp.AISTDataset(dataset)
    with pytest.raises(MidgetError, match="unknown split 'dev'; available: train, val, test, all"):
        ds.names("dev")
    with pytest.raises(MidgetError, match="crossmodal_test.txt: split list not found"):
        ds.names("test")
    line = cli_error(capfd, "eval", "--generated", tmp_path, "--real", f"aistpp:{dataset}", "--split", "dev")
    assert "argument --split: invalid choice: 'dev'" in line and line.endswith("(see midget eval --help)")


# ----------------------------------------------------------------------------- command line

@pytest.fixture
def full_disk(tmp_path):
    """A 64 KiB tmpfs (needs root to mount; skipped otherwise)."""
    d = tmp_path / "full"
    d.mkdir()
    res = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(d)], capture_output=True)
    if res.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({res.stderr.decode().strip() or 'not root'})")
    yield d
    subprocess.run(["umount", str(d)], check=True)


def test_full_disk_leaves_no_half_written_output(bundle_dir, tmp_path, full_disk, capfd):
    """Regression: save_motion wrote the output in place, so a full disk left a truncated
    dance.npz behind, looking complete; it now writes a scratch file and renames it."""
    song = tmp_path / "in.wav"
    sf.write(song, click_track(120, 5.0, 16000)[0], 16000)       # 5 s: 86 kB of joints, 139 kB of features
    for name in ("dance.npz", "dance.bvh", "dance.pkl"):
        line = cli_error(capfd, "generate", song, "-o", full_disk / name, "--bundle", bundle_dir)
        assert line == f"midget: error: {full_disk / name}: cannot write (No space left on device)"
        assert os.listdir(full_disk) == []
    line = cli_error(capfd, "features", song, "-o", full_disk / "f.npy")
    assert "cannot write (No space left on device)" in line and os.listdir(full_disk) == []


@pytest.mark.parametrize("args,match", [
    (["generate", "{song}", "-o", "{tmp}/d.npz", "--seed", "-1"], "--seed must be 0 or more, got -1"),
    (["generate", "{song}", "-o", "{tmp}/d.npz", "--seed", "x"], "generate: argument --seed: invalid int value: 'x'"),
    (["generate", "{song}", "-o", "{tmp}/d.npz", "--dancers", "0"], "--dancers must be 1 to 64"),
    (["generate", "{song}", "-o", "{tmp}/d.npz", "--temperature", "-1"], "--temperature must be 0 or more"),
    (["generate", "{song}", "-o", "{tmp}/d.npz", "--temperature", "nan"], "--temperature must be a finite number, got nan"),
    (["render", "{song}", "-o", "{tmp}/v.mp4", "--smooth", "inf"], "--smooth must be a finite number, got inf"),
    (["generate", "{song}", "-o", "{tmp}/d.txt"], "unknown motion format '.txt'"),
    (["generate", "{song}", "-o", "{tmp}/a-file/d.npz"], "a-file: output directory does not exist"),
    (["generate", "{song}", "-o", "/proc/d.npz"], "/proc/d.npz: cannot write"),
    (["record", "{song}", "--out", "{tmp}/a-file/s", "--seed", "-3"], "--seed must be 0 or more, got -3"),
    (["record", "{song}", "--out", "{tmp}/a-file/s"], "a-file/s: cannot record here"),
    (["record", "{song}", "--out", "{tmp}/s", "--size", "wide"], "--size 'wide': expected WIDTHxHEIGHT"),
    (["render", "{song}", "-o", "{tmp}/v.mp4", "--size", "8x8"], "width and height must be 16 to 8192"),
    (["render", "{song}", "-o", "{tmp}/v.gif"], "expected a video file name ending in"),
    (["render", "{song}", "-o", "{tmp}/v.mp4", "--fps", "0"], "--fps must be in (0, 240]"),
    (["live", "--input", "{song}", "--size", "10x10"], "width and height must be 16 to 8192"),
    (["live", "--input", "{song}", "--vmc", "no.such.host.invalid:39539"], "host 'no.such.host.invalid' does not resolve"),
    (["live", "--input", "{song}", "--vmc", "127.0.0.1:0"], "port must be 1-65535"),
    (["live", "--input", "{song}", "--osc", "127.0.0.1:port"], "port must be a number"),
    (["live", "--input", "{song}", "--blocksize", "many"], "live: argument --blocksize: invalid int value"),
    (["train", "vqvae", "--preset", "huge", "--data", "synthetic", "--out", "{tmp}/r"],
     "train vqvae: argument --preset: invalid choice: 'huge'"),
    (["train", "vqvae", "--data", "aistpp:{tmp}/none", "--out", "{tmp}/r", "--steps", "0"], "--steps must be at least 1"),
    (["train", "vqvae", "--data", "synthetic", "--out", "{tmp}/r", "--root-weight", "nan"], "--root-weight must be 0 or more, got nan"),
    (["soak", "--hours", "1", "--preset", "huge"], "soak: argument --preset: invalid choice: 'huge'"),
    (["soak", "--hours", "0"], "--hours must be in (0, 1000]"),
    (["soak", "--hours", "1", "--seed", "-1"], "--seed must be 0 or more"),
    (["nonesuch"], "argument COMMAND: invalid choice: 'nonesuch'"),
    (["generate"], "generate: the following arguments are required: song, -o/--output"),
])
def test_cli_misuse_is_one_line_exit_2(args, match, bundle_dir, tmp_path, capfd):
    song = tmp_path / "in.wav"
    sf.write(song, tone(0.5), SR)
    (tmp_path / "a-file").write_text("")
    argv = [a.replace("{song}", str(song)).replace("{tmp}", str(tmp_path)) for a in args]
    if argv[0] in ("generate", "record", "render", "live"):
        argv += ["--bundle", str(bundle_dir)]
    before = sorted(p.name for p in tmp_path.iterdir())
    line = cli_error(capfd, *argv)
    assert match in line, line
    assert sorted(p.name for p in tmp_path.iterdir()) == before     # nothing written


def test_the_stream_reads_what_load_audio_reads_with_the_same_refusals(tmp_path):
    """AudioStream (strict) is load_audio's reader: NaN found mid-file is refused at the end."""
    path = tmp_path / "n.wav"
    _nan(path, np.nan)
    with AudioStream(path) as s, pytest.raises(MidgetError, match="3 non-finite samples"):
        for _ in s.blocks(1000):
            pass
    with AudioStream(path, strict=False) as s:                  # the live reader passes them on
        assert int(np.isnan(np.concatenate(list(s.blocks(1000)))).sum()) == 3
