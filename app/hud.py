"""Heads-up display drawn over the preview: tempo, beat, latency, load, recording, faults.

Faults are counted, never hidden: input overflows and gaps (xruns), chunks skipped
to catch up, frames shown late (a held pose because its chunk was not there yet),
dancers reset after a generation error, and a lost input.

`HudState` is what the live engine reports each frame. `HudRenderer` turns it into a
few textured quads: text is rasterised with Pillow's built-in font into small
textures, cached by content so a steady HUD costs no rasterising, and drawn by
shaders/hud.vert + hud.frag in pixel coordinates with alpha blending.
"""

from __future__ import annotations

import functools
from collections import OrderedDict
from dataclasses import dataclass

import moderngl
import numpy as np
from PIL import Image, ImageDraw, ImageFont

# Keys and what they do, shown by the help panel (the window binds the same keys).
HELP_LINES = (
    ("space", "pause / resume"),
    ("r", "record on / off"),
    ("n", "new dancer seed"),
    ("+ / -", "temperature up / down"),
    ("] / [", "add / remove a dancer"),
    ("b", "next model"),
    ("y", "next dance style (auto, then each)"),
    ("t", "tap tempo (2 or more taps)"),
    (", / .", "beat 10 ms earlier / later"),
    ("j / k / l", "halve / double / lock tempo"),
    ("0", "beat clock back to the tracker"),
    ("c", "next camera"),
    ("f", "fullscreen"),
    ("h", "show / hide this help"),
    ("q / Esc", "quit"),
    ("drag / wheel", "orbit / zoom"),
)

# What the status line's fields measure, shown by the help panel under the keys.
HUD_LINES = (
    ("clock", "tracker / tapped / external / locked"),
    ("latency", "p99 audio in -> its pose ready"),
    ("load", "generation time / 133 ms chunk"),
    ("fps", "frames drawn a second"),
    ("xruns", "input overflows and gaps"),
    ("skipped", "chunks skipped to catch up"),
    ("late", "frames shown held: chunk late"),
    ("resets", "dancers reset after a fault"),
)

BEAT_COLOR = (1.0, 0.82, 0.25)
REC_COLOR = (0.95, 0.15, 0.12)


@dataclass
class HudState:
    """What the HUD shows; None hides a field the engine does not know yet."""

    bpm: float | None = None
    beat_flash: float = 0.0          # 0..1: 1 on a beat, decaying until the next
    clock: str | None = None         # the beat clock's source (BeatControl.status(): tracker, tapped, ...)
    latency_ms: float | None = None  # p99 of audio block in -> its pose ready for the renderer
    load: float | None = None        # generation time / real-time budget
    fps: float | None = None         # frames drawn a second
    dancers: int = 1
    temperature: float | None = None
    style: str | None = None         # the dance style in use (None: the model has no styles)
    style_auto: bool = False         # picked from the music (--style auto)
    recording: bool = False
    paused: bool = False
    message: str = ""
    xruns: int = 0                   # input overflows + gaps the engine filled with silence
    skipped: int = 0                 # chunks skipped to catch up
    late: int = 0                    # frames shown from a held pose: their chunk was late
    resets: int = 0                  # dancers reset after a generation error or NaN output
    input_lost: bool = False         # the input is away; the dance goes on to silence
    show_help: bool = False
    hint: bool = True                # the "h  help" hint in the corner (off in videos: no keys)


def beat_flash(phase: float, sharpness: float = 4.0) -> float:
    """Flash intensity for a beat phase in [0, 1) (0 = on the beat): (1 - phase)^sharpness."""
    return float((1.0 - min(max(phase, 0.0), 1.0)) ** sharpness)


def status_line(state: HudState) -> str:
    """The one-line status text: only the fields that are known."""
    parts = []
    parts.append("BPM --" if state.bpm is None else f"BPM {state.bpm:.1f}")
    if state.clock is not None:
        parts.append(f"clock {state.clock}")
    if state.latency_ms is not None:
        parts.append(f"latency {state.latency_ms:.0f} ms")
    if state.load is not None:
        parts.append(f"load {100.0 * state.load:.0f}%")
    if state.fps is not None:
        parts.append(f"fps {state.fps:.0f}")
    parts.append(f"dancers {state.dancers}")
    if state.temperature is not None:
        parts.append(f"temp {state.temperature:.2f}")
    if state.style is not None:
        parts.append(f"style {state.style}{' (auto)' if state.style_auto else ''}")
    for label, n in (("xruns", state.xruns), ("skipped", state.skipped), ("late", state.late),
                     ("resets", state.resets)):
        if n:
            parts.append(f"{label} {n}")
    if state.input_lost:
        parts.append("NO INPUT")
    return "   ".join(parts)


def font_size(height: int) -> int:
    """Text height in pixels for a framebuffer `height` pixels tall."""
    return int(min(max(round(height / 45), 12), 36))


@functools.lru_cache(maxsize=8)
def _font(size: int) -> ImageFont.ImageFont | ImageFont.FreeTypeFont:
    return ImageFont.load_default(size=size)


def text_image(columns: tuple[str, ...] | str, size: int, backdrop: float = 0.55,
               gap: int | None = None) -> np.ndarray:
    """Rasterise text as (H, W, 4) uint8 RGBA, first row on top.

    `columns` is one string or several, each with lines split on newlines, laid out
    left to right `gap` pixels apart. White text on a translucent black box (alpha
    `backdrop`) with a small margin, so it stays readable over any floor or dancer
    colour; tinting happens in the shader. The height depends only on the number of
    lines, so HUD rows line up whatever the glyphs.
    """
    font = _font(size)
    ascent, descent = font.getmetrics()
    line = ascent + descent
    lead = size // 3
    pad = max(size // 3, 3)
    gap = 2 * size if gap is None else gap
    cols = [columns] if isinstance(columns, str) else list(columns)
    col_lines = [c.split("\n") for c in cols]
    col_widths = [max(int(np.ceil(font.getlength(t))) for t in lines) for lines in col_lines]
    n_lines = max(len(lines) for lines in col_lines)
    width = sum(col_widths) + gap * (len(cols) - 1) + 2 * pad
    height = n_lines * line + (n_lines - 1) * lead + 2 * pad
    img = Image.new("RGBA", (width, height), (0, 0, 0, int(255 * backdrop)))
    draw = ImageDraw.Draw(img)
    x = pad
    for lines, col_w in zip(col_lines, col_widths):
        for i, t in enumerate(lines):
            draw.text((x, pad + i * (line + lead)), t, font=font, fill=(255, 255, 255, 255))
        x += col_w + gap
    return np.asarray(img, dtype=np.uint8)


@functools.lru_cache(maxsize=8)
def line_height(size: int) -> int:
    """Height in pixels of one line of HUD text at `size`, backdrop included."""
    return text_image("Hg", size).shape[0]


class HudRenderer:
    """Draws a `HudState` over the current framebuffer with one small shader program."""

    CACHE_SIZE = 48

    def __init__(self, ctx: moderngl.Context, program: moderngl.Program):
        self.ctx = ctx
        self.program = program
        corners = np.array([0, 0, 1, 0, 0, 1, 1, 1], dtype="f4")
        self._vbo = ctx.buffer(corners.tobytes())
        self._vao = ctx.vertex_array(program, [(self._vbo, "2f", "in_corner")])
        self._cache: OrderedDict[tuple, moderngl.Texture] = OrderedDict()

    # -------------------------------------------------------------- primitives

    def _texture(self, text: str | tuple[str, ...], size: int) -> moderngl.Texture:
        key = (text, size)
        tex = self._cache.get(key)
        if tex is None:
            rgba = text_image(text, size)
            tex = self.ctx.texture((rgba.shape[1], rgba.shape[0]), 4, rgba.tobytes())
            tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
            self._cache[key] = tex
            while len(self._cache) > self.CACHE_SIZE:
                self._cache.popitem(last=False)[1].release()
        else:
            self._cache.move_to_end(key)
        return tex

    def _quad(self, rect, mode: int, color) -> None:
        self.program["u_rect"].value = tuple(float(v) for v in rect)
        self.program["u_mode"].value = mode
        self.program["u_color"].value = tuple(float(c) for c in color)
        self._vao.render(moderngl.TRIANGLE_STRIP)

    def text(self, text: str | tuple[str, ...], x: float, y: float, size: int, color=(1, 1, 1, 1)) -> tuple[int, int]:
        """Draw text with its top-left corner at pixel (x, y); returns its (width, height)."""
        tex = self._texture(text, size)
        tex.use(0)
        self.program["u_texture"].value = 0
        self._quad((round(x), round(y), tex.width, tex.height), 0, color)
        return tex.width, tex.height

    # -------------------------------------------------------------- layout

    def draw(self, state: HudState, width: int, height: int) -> None:
        """Draw the HUD for a framebuffer of `width` x `height` pixels (already bound)."""
        ctx = self.ctx
        ctx.disable(moderngl.DEPTH_TEST | moderngl.CULL_FACE)
        ctx.enable(moderngl.BLEND)
        # Keep the destination alpha (1 after the floor): a window stays opaque.
        ctx.blend_func = moderngl.SRC_ALPHA, moderngl.ONE_MINUS_SRC_ALPHA, moderngl.ZERO, moderngl.ONE
        ctx.blend_equation = moderngl.FUNC_ADD
        self.program["u_screen"].value = (float(width), float(height))
        size = font_size(height)
        margin = size // 2 + 4

        # Beat light, then the status line beside it.
        _, line_h = self.text(status_line(state), margin + line_height(size) + margin // 2,
                              margin, size)
        flash = 0.15 + 0.85 * min(max(state.beat_flash, 0.0), 1.0) if state.bpm else 0.15
        self._quad((margin, margin, line_h, line_h), 2, (*BEAT_COLOR, flash))
        if state.message:
            self.text(state.message, margin, margin + line_h + margin // 2, size)

        if state.recording:
            tex_w = self._texture("REC", size).width
            x = width - margin - tex_w
            self.text("REC", x, margin, size, (1.0, 0.9, 0.9, 1.0))
            self._quad((x - line_h - margin // 2, margin, line_h, line_h), 2, (*REC_COLOR, 1.0))
        if state.paused:
            tex_w = self._texture("PAUSED", size * 2).width
            self.text("PAUSED", (width - tex_w) / 2, margin, size * 2)

        if state.show_help:
            self._help(width, height, size)
        elif state.hint:
            self.text("h  help", margin, height - margin - line_height(size) - size // 2, size,
                      (1, 1, 1, 0.6))
        ctx.disable(moderngl.BLEND)

    def _help(self, width: int, height: int, size: int) -> None:
        keys = "keys\n" + "\n".join(k for k, _ in HELP_LINES) + "\n\nHUD\n" + "\n".join(k for k, _ in HUD_LINES)
        actions = "\n" + "\n".join(what for _, what in HELP_LINES) + "\n\n\n" + "\n".join(
            what for _, what in HUD_LINES)
        tex = self._texture((keys, actions), size)
        self.text((keys, actions), (width - tex.width) / 2, (height - tex.height) / 2, size)

    def release(self) -> None:
        for tex in self._cache.values():
            tex.release()
        self._cache.clear()
        self._vao.release()
        self._vbo.release()

