"""`midget demo`: the main job out of the box (what `make demo` runs).

With a display, an audio input device and the shipped default model, it opens the live
preview on the default input. Otherwise (a server) it renders a 20 s demo song from
the synthetic corpus headless into demo.mp4 and says where it is.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from app.commands.generate import add_avatar_args, load_avatar_arg


def register(sub) -> None:
    p = sub.add_parser("demo", help="open the live preview, or render a demo video on a server",
                       description="With a display and an input device: `midget live` with the default "
                       "model. Without them: render a demo song (built-in synthetic music) to an mp4.")
    p.add_argument("-o", "--output", default="demo.mp4", help="video to write on a server (default demo.mp4)")
    p.add_argument("--seconds", type=float, default=20.0, help="length of the demo song (default 20)")
    p.add_argument("--style", default="house", help="style of the demo song (default house)")
    p.add_argument("--render", action="store_true", help="render the video even when a display is available")
    add_avatar_args(p, "the dancer is drawn as it (docs/avatar.md)")
    p.set_defaults(func=run)


def _live_possible() -> str | None:
    """None when a live session can open, else the reason it cannot."""
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return "no display"
    from app.audio_input import find_input_device, import_sounddevice
    from midget.errors import MidgetError
    try:
        find_input_device(import_sounddevice(), None)
    except MidgetError as exc:
        return str(exc).split(";")[0]
    return None


def run(args) -> int:
    from midget.bundle import available
    from midget.errors import MidgetError

    if args.seconds <= 0 or args.seconds > 600:
        raise MidgetError(f"--seconds must be in (0, 600], got {args.seconds}")
    import torch
    torch.set_num_threads(1)  # as the generation commands' default --threads
    avatar = load_avatar_arg(args)
    have_model = "default" in available()
    reason = "asked to render" if args.render else _live_possible()
    if reason is None and have_model:
        from app.live import LiveApp, LiveOptions
        print("midget demo: live preview on the default input with the default model (q quits)")
        return LiveApp(LiveOptions(avatar=args.avatar, bone_map=args.bone_map)).run()
    return render_demo(Path(args.output), args.seconds, args.style, have_model, reason or "no default model",
                       avatar)


def render_demo(out: Path, seconds: float, style: str, have_model: bool, reason: str, avatar=None) -> int:
    import soundfile as sf

    from app.video import render_video
    from midget.data.synthetic import synth_dance

    audio, sr, joints = synth_dance(style, seconds, seed=0)
    rotations = None
    if have_model:
        from midget.bundle import load_bundle
        from midget.generate import generate
        from midget.device import resolve_device
        motion = generate(load_bundle("default", device=resolve_device("auto")), audio, sr)
        joints, rotations, what = motion.joints, motion.rotations, "the default model's dance"
    else:
        what = "the built-in choreographer's dance (no default model is shipped yet)"
    with tempfile.TemporaryDirectory() as tmp:
        wav = Path(tmp) / "demo.wav"
        sf.write(wav, audio, sr, subtype="PCM_16")
        print(f"midget demo: {reason}; rendering {seconds:g} s of synthetic {style} with {what}")
        render_video(joints, out, audio_path=wav, rotations=rotations, avatar=avatar)
    print(f"midget demo: wrote {out.resolve()}")
    return 0
