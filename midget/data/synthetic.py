"""The built-in synthetic corpus: procedural music paired with choreography, AIST++ layout.

`generate_corpus(out_dir, count, seconds, seed, styles=None, progress=True)` writes the
corpus (motions/, wavs/, beats/, splits/, manifest.json) and returns the directory;
`STYLES` names the music styles. The data card is docs/synthetic-data.md.

What is generated: each track is planned (tempo 84-158 BPM with optional slow drift, 4/4
or 3/4, phrases of 4 or 8 bars, sections intro/groove/build/drop/breakdown) and rendered
with numpy (synthesised drum kit with fills, bass, chords, optional lead). Dancers with
personal styles then dance it: movement primitives authored on the beat grid, chosen per
bar from the style's vocabulary, mirrored, energy following the sections, solved onto the
SMPL skeleton with exact bone lengths and feet on the floor.
"""

import numpy as np

from midget import skeleton
from midget.data.synth import choreo
from midget.data.synth.corpus import generate_corpus
from midget.data.synth.music import SR, STYLE_SPECS, STYLES, plan_track, render_track
from midget.errors import MidgetError

__all__ = ["generate_corpus", "STYLES", "render_song", "synth_dance"]


def _plan(style: str | None, seconds: float, rng: np.random.Generator):
    name = style or STYLES[int(rng.integers(len(STYLES)))]
    if name not in STYLE_SPECS:
        raise MidgetError(f"unknown style {name!r}; available: {', '.join(STYLES)}")
    return plan_track(STYLE_SPECS[name], seconds, rng)


def render_song(style: str | None = None, seconds: float = 20.0, seed: int = 0) -> tuple[np.ndarray, int]:
    """One synthetic song (audio (N,) float32, sample rate): the test source of the live
    app and the demo song. `style` None picks one from the seed."""
    rng = np.random.default_rng(seed)
    audio, _ = render_track(_plan(style, seconds, rng), rng)
    return audio, SR


def synth_dance(style: str | None = None, seconds: float = 20.0, seed: int = 0,
                dancer: int = 0) -> tuple[np.ndarray, int, np.ndarray]:
    """The same song as `render_song` with the built-in choreographer's dance to it:
    (audio, sample rate, joints (T, 24, 3) at 60 fps)."""
    rng = np.random.default_rng(seed)
    plan = _plan(style, seconds, rng)
    audio, _ = render_track(plan, rng)
    poses, root, _ = choreo.dance(plan, choreo.make_dancer(dancer, seed), np.random.default_rng([seed, 1]),
                                  int(round(seconds * 60)))
    return audio, SR, skeleton.smpl_to_joints(poses, root)
