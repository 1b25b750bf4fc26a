import pathlib

import contextlib
import dataclasses
import os
import select
import shutil
import subprocess

import pytest
import torch

ROOT = pathlib.Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data"
DWM = ROOT.parent / "shared" / "data" / "dwm"     # Dance with Melody (read in place, never copied)


def dwm_song(folder: str, seconds: float):
    """The first `seconds` of a Dance with Melody song from where its dance starts, (audio,
    sr); the test is skipped when the data is absent."""
    import json

    if not (DWM / folder / "audio.mp3").is_file():
        pytest.skip(f"{DWM / folder}: the Dance with Melody data is not here (../shared/data/dwm)")
    from midget.audio.io import load_audio
    audio, sr = load_audio(DWM / folder / "audio.mp3")
    start = int(json.loads((DWM / folder / "config.json").read_text())["start_position"] / 25 * sr)
    return audio[start:start + int(seconds * sr)], sr


@pytest.fixture
def data_dir() -> pathlib.Path:
    return DATA


@pytest.fixture(scope="module")
def one_torch_thread():
    """One torch thread for a module's tests (as the live engine runs), restored after."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def tiny_bundle(lookahead: int = 0, seed: int = 0, beat_dim: int = 0, styles: tuple[str, ...] = ()):
    """A complete `tiny` model with random weights: enough for every property of the
    generation path that holds for any weights (streaming = offline, timing, I/O).
    `beat_dim` > 0: a GPT that also reads the beat clock (beatguide.BEAT_INPUTS);
    `styles`: a style-conditioned GPT (midget/style.py)."""
    from midget.audio.features import feature_dim
    from midget.bundle import Bundle, build_models
    from midget.config import preset

    cfg = preset("tiny")
    d = feature_dim(cfg.features)
    cfg = dataclasses.replace(cfg, music=dataclasses.replace(cfg.music, in_dim=d),
                              gpt=dataclasses.replace(cfg.gpt, lookahead_codes=lookahead, beat_dim=beat_dim,
                                                      styles=tuple(styles)))
    torch.manual_seed(seed)
    vq, music, gpt = build_models(cfg)
    with torch.no_grad():  # one training-mode pass seeds the codebooks from encoder outputs
        vq.train()(torch.randn(8, 64, 72))
    stats = {"feat_mean": torch.zeros(d), "feat_std": torch.ones(d) * 3}
    return Bundle(cfg, vq, music, gpt, stats).eval()


@contextlib.contextmanager
def osc_receiver():
    """A loopback OSC server on a free port: yields (server, received), received the
    (address, args) of every message its `handle_request()` took in (2 s timeout each)."""
    from pythonosc.dispatcher import Dispatcher
    from pythonosc.osc_server import BlockingOSCUDPServer

    got = []
    d = Dispatcher()
    d.set_default_handler(lambda addr, *args: got.append((addr, args)))
    srv = BlockingOSCUDPServer(("127.0.0.1", 0), d)
    srv.timeout = 2.0
    try:
        yield srv, got
    finally:
        srv.server_close()


@pytest.fixture(scope="session")
def xvfb_display():
    """A private Xvfb server; yields its DISPLAY name."""
    exe = shutil.which("Xvfb")
    if exe is None:
        pytest.skip("Xvfb is not installed (make setup installs Debian's xvfb)")
    read_fd, write_fd = os.pipe()
    proc = subprocess.Popen([exe, "-displayfd", str(write_fd), "-screen", "0", "800x600x24",
                             "-nolisten", "tcp"], pass_fds=(write_fd,),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(write_fd)
    # Xvfb writes "N\n" once it accepts connections; read up to the newline (closing the
    # pipe before Xvfb finished writing would kill it with SIGPIPE).
    text = b""
    while not text.endswith(b"\n") and select.select([read_fd], [], [], 15)[0]:
        chunk = os.read(read_fd, 64)
        if not chunk:
            break
        text += chunk
    os.close(read_fd)
    if not text.strip().isdigit():
        proc.kill()
        pytest.fail("Xvfb did not report a display number within 15 s")
    yield f":{text.decode().strip()}"
    proc.terminate()
    proc.wait(10)
