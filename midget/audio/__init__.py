"""Audio in: file loading (`load_audio`) and the causal `MusicFrontend`.

The frontend turns audio of any rate and channel count into one feature frame
per motion frame (60 fps, D = `feature_dim(cfg)` columns named by
`feature_names(cfg)`); offline extraction is the same streaming object fed a
whole file. `signals` holds synthetic test signals (click tracks, sines).
"""

from midget.audio.features import (BEAT_FLAG, FEATURE_NAMES, ONSET_FLAG, MusicFrontend, bpm_of,
                                   column, feature_dim, feature_names)
from midget.audio.io import load_audio
from midget.audio.signals import click_track, sine

__all__ = ["BEAT_FLAG", "FEATURE_NAMES", "ONSET_FLAG", "MusicFrontend", "bpm_of", "column",
           "feature_dim", "feature_names", "load_audio", "click_track", "sine"]
