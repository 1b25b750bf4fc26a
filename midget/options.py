"""How a dance is generated: the settings every generation path takes, in one frozen dataclass.

`GenerationOptions` is made once (by the command line from its flags, by a test, by the live
app) and passed down whole: `DanceSession`, `generate`, `dances_for_split`, the live `Engine`,
the benchmarks and the evaluation all take it. It is validated when it is made, NaN and
infinity included, so every path refuses the same values with the same one-line error naming
the option (`OptionError`; the command line names the flag instead).

Two settings belong to the model unless a caller overrides them: how many code pairs beat
guidance draws a step (`beat_guide`) and how much it penalises jerk (`guide_jerk`). They are
None until `for_bundle(info)` fills them from the bundle's info, once, where a session starts:
a bundle that dances best plainly sampled records ``beat_guide: 0``, one without
``guide_jerk`` is scored without the jerk term.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass

from midget.errors import MidgetError

BEAT_GUIDE = 4          # code pairs a step draws and chooses among (midget/beatguide.py), unless the bundle says
GUIDE_JERK = 0.0        # the guidance's jerk penalty for a bundle that records none (no jerk term)
SMOOTH = 0.5            # causal smoothing of what leaves a session: one frame of delay (midget/smoothing.py)
MAX_DANCERS = 64        # dancers one session runs (one batched model call)
MAX_BEAT_GUIDE = 256    # code pairs a step may draw
PRECISIONS = ("fp32", "bf16", "fp16", "int8")   # the GPT's arithmetic (midget.bundle.Bundle.set_precision)


class OptionError(MidgetError):
    """A generation setting out of range: `option` (the field's name) and the `problem`."""

    def __init__(self, option: str, problem: str):
        self.option, self.problem = option, problem
        super().__init__(f"{option} {problem}")


@dataclass(frozen=True)
class GenerationOptions:
    seed: int = 0                   # the first dancer's sampling seed; dancer k uses seed + k
    temperature: float = 1.0        # sampling temperature (0: greedy, never guided)
    top_k: int | None = None        # sample among the k most likely codes (None: all)
    dancers: int = 1                # dancers of one session, 1 to MAX_DANCERS
    beat_guide: int | None = None   # draws a step, 0 or 1 plain sampling (None: the bundle's, for_bundle)
    guide_jerk: float | None = None  # the guidance's jerk penalty (None: the bundle's, for_bundle)
    foot_lock: bool = True          # planted feet pinned in what leaves the session (midget/footlock.py)
    smooth: float = SMOOTH          # causal smoothing share S, 0 <= S < 1 (0: off)
    style: str | None = None        # a style name of the bundle, "auto", or None (auto where it has styles)
    precision: str = "fp32"         # the GPT's arithmetic: one of PRECISIONS

    def __post_init__(self):
        _integer("seed", self.seed, 0)
        _number("temperature", self.temperature, 0.0)
        if self.top_k is not None:
            _integer("top_k", self.top_k, 1)
        _integer("dancers", self.dancers, 1, MAX_DANCERS)
        if self.beat_guide is not None:
            _integer("beat_guide", self.beat_guide, 0, MAX_BEAT_GUIDE)
        if self.guide_jerk is not None:
            _number("guide_jerk", self.guide_jerk, 0.0)
        if not isinstance(self.foot_lock, bool):
            raise OptionError("foot_lock", f"must be True or False, got {self.foot_lock!r}")
        _real("smooth", self.smooth)
        if not 0 <= self.smooth < 1:
            raise OptionError("smooth", f"must be at least 0 and below 1, got {self.smooth:g}")
        if self.style is not None and (not isinstance(self.style, str) or not self.style.strip()):
            got = "an empty string" if isinstance(self.style, str) else repr(self.style)
            raise OptionError("style", f"must be a style name or auto, got {got}")
        if self.precision not in PRECISIONS:
            raise OptionError("precision", f"must be one of {', '.join(PRECISIONS)}, got {self.precision!r}")

    def replace(self, **changes) -> "GenerationOptions":
        """A copy with `changes`, validated like any other."""
        return dataclasses.replace(self, **changes)

    def for_bundle(self, info: dict) -> "GenerationOptions":
        """The bundle's own settings (its info's "beat_guide", "guide_jerk") where these are None."""
        return self.replace(
            beat_guide=int(info.get("beat_guide", BEAT_GUIDE)) if self.beat_guide is None else self.beat_guide,
            guide_jerk=float(info.get("guide_jerk", GUIDE_JERK)) if self.guide_jerk is None else self.guide_jerk)

    def summary(self, sep: str = "; ") -> str:
        """The settings in a few words for a report's footer: guidance, foot lock and
        smoothing always, the others where they differ from the defaults."""
        guide = "the bundle's" if self.beat_guide is None else self.beat_guide
        words = [f"beat guide {guide}",
                 f"foot lock {'on' if self.foot_lock else 'off'}", f"smoothing {self.smooth:g}"]
        base = GenerationOptions()
        for name in ("temperature", "top_k", "style", "precision"):
            if getattr(self, name) != getattr(base, name):
                words.append(f"{name.replace('_', ' ')} {getattr(self, name)}")
        return sep.join(words)

    @property
    def guided(self) -> bool:
        """Whether a step chooses among several draws (resolved options; greedy never is)."""
        return (self.beat_guide or 0) > 1 and self.temperature > 0


def _integer(name: str, value, low: int, high: int | None = None) -> None:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise OptionError(name, f"must be a whole number, got {value!r}")
    if value < low or (high is not None and value > high):
        bound = f"{low} to {high}" if high is not None else f"at least {low}" if low else "0 or more"
        raise OptionError(name, f"must be {bound}, got {value}")


def _real(name: str, value) -> None:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise OptionError(name, f"must be a finite number, got {value!r}")


def _number(name: str, value, low: float) -> None:
    _real(name, value)
    if value < low:
        raise OptionError(name, f"must be {low:g} or more, got {value:g}")
