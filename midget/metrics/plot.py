"""Beat-alignment figure in the style of the paper's Fig. 6: the smoothed mean joint speed
of a dance with its motion beats (purple dashed) and the music beats (green dashed)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from midget.errors import MidgetError
from midget import beats as bt


def plot_beat_alignment(joints: np.ndarray, music_beat_frames, path, title: str = "",
                        fps: float = 60.0) -> Path:
    """Write a PNG of the speed curve with music and dance beats; returns the path."""
    plt = pyplot()
    path = Path(path)
    speed = bt.smoothed_speed(joints) * fps                    # (T-1,) m/s
    dance = bt.motion_beats(joints)
    t = np.arange(len(speed)) / fps
    fig, ax = plt.subplots(figsize=(12, 3.2), dpi=100)
    ax.plot(t, speed, color="black", lw=1.2, label="mean joint speed (smoothed)")
    for i, b in enumerate(dance):
        ax.axvline(b / fps, color="tab:purple", ls="--", lw=0.9, label="dance beats" if i == 0 else None)
    if music_beat_frames is not None:
        music = bt.clip_to_motion(np.asarray(music_beat_frames), len(joints))
        for i, b in enumerate(music):
            ax.axvline(b / fps, color="tab:green", ls="--", lw=0.9, label="music beats" if i == 0 else None)
        score = bt.beat_align_score(music, dance)
        title = f"{title}  BA {score:.3f}" if np.isfinite(score) else title
    ax.set_xlabel("time (s)")
    ax.set_ylabel("speed (m/s)")
    ax.set_xlim(0, max(t[-1], 1.0 / fps))
    ax.set_title(title, fontsize=10)
    ax.legend(loc="upper right", fontsize=8, ncol=3)
    fig.tight_layout()
    return save_png(fig, path)


def pyplot():
    """matplotlib's pyplot, drawing to files (the Agg backend: no display needed)."""
    import matplotlib  # slow to import, and only figures need it: loaded when one is drawn
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def save_png(fig, path) -> Path:
    """Write a figure as PNG and close it; returns the path. A file that cannot be written is
    a one-line MidgetError naming it."""
    path = Path(path)
    try:
        fig.savefig(path, format="png")
    except OSError as exc:
        raise MidgetError(f"{path}: cannot write ({exc.strerror})") from None
    finally:
        pyplot().close(fig)
    return path
