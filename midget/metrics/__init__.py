"""The literature's dance metrics: kinetic and geometric features, FID, diversity, Beat
Align Score and Beat Consistency, computed as the published AIST++ numbers were; and the
physical checks (EDGE's PFC, bone-length CV, foot sliding, ground penetration, jitter).

Every function takes joints (T, 24, 3), y-up metres at 60 fps; `prepare_joints` converts
other frame rates (linear interpolation) and z-up data (by a named option).
"""

from midget.beats import beat_align_score, beat_consistency, beat_frames, beat_frames_from_flags, motion_beats
from midget.metrics.evaluate import CUT_FRAMES, EvalReport, Scores, evaluate, motion_features
from midget.metrics.fid import diversity, fid, normalize
from midget.metrics.geometric import geometric_features
from midget.metrics.kinetic import kinetic_features
from midget.metrics.physical import (bone_length_cv, foot_sliding, ground_penetration, jitter, pfc,
                                     physical_scores)
from midget.metrics.prepare import prepare_joints

__all__ = [
    "CUT_FRAMES", "EvalReport", "Scores", "beat_align_score", "beat_consistency",
    "beat_frames", "beat_frames_from_flags", "bone_length_cv", "diversity", "evaluate", "fid",
    "foot_sliding", "geometric_features", "ground_penetration", "jitter", "kinetic_features",
    "motion_beats", "motion_features", "normalize", "pfc", "physical_scores", "prepare_joints",
]
