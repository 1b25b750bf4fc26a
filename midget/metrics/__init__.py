"""The literature's dance metrics: kinetic and geometric features, FID, diversity, Beat
Align Score and Beat Consistency, computed as the published AIST++ numbers were.

Every function takes joints (T, 24, 3), y-up metres at 60 fps; `prepare_joints` converts
other frame rates (linear interpolation) and z-up data (by a named option).
"""

from midget.metrics.beats import (beat_align_score, beat_consistency, beat_frames,
                                  beat_frames_from_flags, motion_beats)
from midget.metrics.evaluate import CUT_FRAMES, EvalReport, Scores, evaluate, motion_features
from midget.metrics.fid import diversity, fid, normalize
from midget.metrics.geometric import geometric_features
from midget.metrics.kinetic import kinetic_features
from midget.metrics.prepare import prepare_joints

__all__ = [
    "CUT_FRAMES", "EvalReport", "Scores", "beat_align_score", "beat_consistency",
    "beat_frames", "beat_frames_from_flags", "diversity", "evaluate", "fid",
    "geometric_features", "kinetic_features", "motion_beats", "motion_features",
    "normalize", "prepare_joints",
]
