"""The style of a training sequence from the genre code of its name: the one mapping training
uses (`midget train gpt --styles`; the styles themselves, and `auto`, are midget/style.py's).

`style_of(name)` reads the genre code of an AIST++-layout name (``g{GENRE}_s..._m..._ch..``).
The codes: the built-in synthetic corpus's (`midget.data.synth.music.STYLE_SPECS`: HS house,
..., WZ waltz), Dance with Melody's (`midget.data.dwm.GENRES`: DC cha-cha, DR rumba, DT tango,
DW waltz), AIST++'s ten genres and the CMU salsa import's SA. A genre is one style wherever it
comes from: the synthetic corpus's waltz and Dance with Melody's share the name "waltz" (and
AIST++'s HO the synthetic "house"), so in a mix of the two they share one embedding. A mixed
corpus's source tag (``gM0HS...``, midget/data/mix.py) is skipped.
"""

from __future__ import annotations

import re
from functools import lru_cache

from midget.data import dwm
from midget.data.aistpp import parse_name
from midget.data.synth.music import STYLE_SPECS
from midget.errors import MidgetError

# AIST++'s genre codes (Li et al. 2021) and the CMU salsa import's (midget/data/realmotion.py).
AISTPP_GENRES = {"BR": "breaking", "PO": "popping", "LO": "locking", "MH": "middle-hip-hop",
                 "LH": "la-hip-hop", "HO": "house", "WA": "waacking", "KR": "krump",
                 "JS": "street-jazz", "JB": "ballet-jazz", "SA": "salsa"}


@lru_cache(maxsize=1)
def genre_styles() -> dict[str, str]:
    """Genre code of a sequence name -> style name, for every corpus the project reads."""
    table = dict(AISTPP_GENRES)
    table.update({spec.code: name for name, spec in STYLE_SPECS.items()})
    table.update({dwm.GENRES[k]: dwm.STYLES[k] for k in dwm.GENRES})
    return table


def style_of(name: str) -> str:
    """The style of a sequence from its name's genre code (module docstring)."""
    genre = parse_name(name)["genre"]
    code = re.sub(r"^M\d+", "", genre)        # a mix's source tag (M0, M1, ...) in front
    table = genre_styles()
    if code not in table:
        raise MidgetError(f"{name}: genre code {code!r} names no style; known codes: {', '.join(sorted(table))}")
    return table[code]


def corpus_styles(names) -> tuple[str, ...]:
    """The styles of these sequences, sorted: what `train gpt --styles` gives the GPT."""
    return tuple(sorted({style_of(n) for n in names}))
