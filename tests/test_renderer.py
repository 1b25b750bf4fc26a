"""Renderer checks: camera maths, offscreen EGL frames of known poses, HUD, glfw window.

The GL tests render through Mesa's EGL (no display) and look at pixels the test
locates itself from the camera matrices: projected joints must carry the dancer's
colour, pixels whose view ray misses both dancer and floor the background, the
floor its colour and grid, and a shadow darkens the floor under the dancer only.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from app.hud import HUD_LINES, HudState, REC_COLOR, beat_flash, font_size, line_height, status_line, text_image
from app.render_bench import bench_render
from app.renderer import (BONES, CAMERA_PRESETS, LIGHT_DIR, Camera, FloorTracker, Palette, Renderer,
                          dancer_offsets, parse_color)
from app.window import FramePacer, Window, WindowProcess
from midget.errors import MidgetError
from midget.skeleton import rest_pose, zup_to_yup

W, H = 480, 270
KEY_GREEN = (0.0, 0.8, 0.0)   # a chroma-key background
RED = (0.9, 0.1, 0.1)
BLUE = (0.1, 0.3, 0.95)


def standing(pose: np.ndarray) -> np.ndarray:
    """The pose moved so its lowest joint touches y = 0."""
    return pose - np.array([0.0, pose[:, 1].min(), 0.0])


def t_pose() -> np.ndarray:
    return standing(rest_pose())


def aist_pose(data_dir) -> np.ndarray:
    """Frame 40 of a real AIST++ slice (z-up in the file), y-up, centred on the pelvis in x/z."""
    path = data_dir / "aistpp_joints" / "gBR_sBM_cAll_d04_mBR0_ch02_slice0.csv"
    frame = zup_to_yup(np.loadtxt(path, delimiter=",")[40].reshape(24, 3))
    return standing(frame - np.array([frame[0, 0], 0.0, frame[0, 2]]))


# ----------------------------------------------------------------------------- geometry helpers

def view_proj(cam: Camera, w: int, h: int) -> np.ndarray:
    return cam.projection(w / h) @ cam.view()


def to_pixels(cam: Camera, points: np.ndarray, w: int, h: int) -> np.ndarray:
    """Pixel (x, y) of world points, computed here from the camera's two matrices."""
    clip = np.c_[points, np.ones(len(points))] @ view_proj(cam, w, h).T
    ndc = clip[:, :2] / clip[:, 3:]
    return np.c_[(ndc[:, 0] + 1) / 2 * w, (1 - ndc[:, 1]) / 2 * h]


def floor_hits(cam: Camera, w: int, h: int, step: int):
    """For a grid of pixel centres: (rows, cols, hit xz (N, 2), hits-floor-plane mask)."""
    rows, cols = np.mgrid[0:h:step, 0:w:step]
    rows, cols = rows.ravel(), cols.ravel()
    ndc = np.c_[(cols + 0.5) / w * 2 - 1, 1 - (rows + 0.5) / h * 2]
    inv = np.linalg.inv(view_proj(cam, w, h))
    near = np.c_[ndc, -np.ones(len(ndc)), np.ones(len(ndc))] @ inv.T
    far = np.c_[ndc, np.ones(len(ndc)), np.ones(len(ndc))] @ inv.T
    near, far = near[:, :3] / near[:, 3:], far[:, :3] / far[:, 3:]
    d = far - near
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -near[:, 1] / d[:, 1]
    hit = near + t[:, None] * d
    ok = (t > 0) & (t <= 1)
    return rows, cols, hit[:, [0, 2]], ok


def segment_distance(px: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance (N, S) from pixels px (N, 2) to 2-D segments a-b (S, 2)."""
    ab = b - a
    t = np.clip(((px[:, None] - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-9), 0, 1)
    return np.linalg.norm(px[:, None] - (a + t[..., None] * ab), axis=-1)


def near_dancers(cam, placed, px, w, h, margin_px):
    """Mask of pixels within margin_px of any projected bone of any dancer."""
    close = np.zeros(len(px), dtype=bool)
    for pos in placed:
        p2 = to_pixels(cam, pos, w, h)
        a = p2[[p for p, _ in BONES]]
        b = p2[[c for _, c in BONES]]
        close |= segment_distance(px, a, b).min(1) < margin_px
    return close


def cos_sim(pixels: np.ndarray, color) -> np.ndarray:
    c = np.asarray(color, dtype=np.float64)
    p = pixels.astype(np.float64)
    return (p @ c) / (np.linalg.norm(p, axis=-1) * np.linalg.norm(c) + 1e-9)


def pixel_at(img, xy):
    x, y = np.floor(xy).astype(int).T
    return img[y, x]


# ----------------------------------------------------------------------------- pure functions

def test_camera_project_agrees_with_matrices_and_centres_the_target():
    cam = Camera(yaw=30.0, pitch=20.0, distance=5.0, target=(0.3, 1.0, -0.2))
    pts = np.array([cam.target, [1.0, 0.5, 0.2], [-0.4, 1.8, 0.6]])
    assert np.allclose(cam.project(pts, W, H), to_pixels(cam, pts, W, H))
    assert np.allclose(cam.project(np.array(cam.target), W, H), [W / 2, H / 2])
    # Seen from the front (yaw 0), +x is to the right of the image and +y is up.
    front = Camera()
    right, up = front.project(np.array([[1.0, 0.9, 0.0], [0.0, 1.9, 0.0]]), W, H)
    assert right[0] > W / 2 and np.isclose(right[1], H / 2)
    assert up[1] < H / 2 and np.isclose(up[0], W / 2)
    assert np.allclose(np.linalg.norm(cam.eye() - np.array(cam.target)), 5.0)


def test_camera_orbit_zoom_and_presets():
    cam = Camera()
    cam.orbit(-30.0, 100.0)
    assert cam.yaw == 330.0 and cam.pitch == 89.0
    cam.zoom(0.5)
    assert cam.distance == 2.25
    cam.next_preset()
    assert (cam.yaw, cam.pitch) == CAMERA_PRESETS[1]


def test_dancer_offsets_and_colours():
    assert np.allclose(dancer_offsets(1, 1.3), [0.0])
    assert np.allclose(dancer_offsets(2, 1.2), [-0.6, 0.6])
    assert np.allclose(dancer_offsets(3, 2.0), [-2.0, 0.0, 2.0])
    assert parse_color("#ff8000") == (1.0, 128 / 255, 0.0)
    assert parse_color("0.1,0.2,0.3") == (0.1, 0.2, 0.3)
    for bad in ("#ff80", "red", "1.5,0,0"):
        with pytest.raises(MidgetError):
            parse_color(bad)


def test_floor_tracker_drops_at_once_and_rises_slowly():
    floor = FloorTracker(rise=0.1)
    assert floor.update(0.5) == 0.5
    assert floor.update(0.2) == 0.2            # a lower foot: at once
    assert np.isclose(floor.update(1.2), 0.3)  # a jump: 10% of the 1 m gap
    assert np.isclose(floor.update(1.2), 0.39)


def test_hud_text_and_flash():
    state = HudState(bpm=120.0, latency_ms=23.4, load=0.314, dancers=2, temperature=1.0)
    assert status_line(state) == "BPM 120.0   latency 23 ms   load 31%   dancers 2   temp 1.00"
    assert status_line(HudState()) == "BPM --   dancers 1"
    faults = HudState(bpm=120.0, fps=59.6, skipped=2, late=3, xruns=1)
    assert status_line(faults) == "BPM 120.0   fps 60   dancers 1   xruns 1   skipped 2   late 3"
    meaning = dict(HUD_LINES)
    assert meaning["latency"].startswith("p99 audio") and "held" in meaning["late"]
    assert beat_flash(0.0) == 1.0 and beat_flash(0.5) == 0.0625 and beat_flash(1.0) == 0.0
    one, other, two = text_image("ace", 16), text_image("HgÅ|", 16), text_image("a\nb", 16)
    assert one.shape[0] == other.shape[0] == line_height(16)
    assert two.shape[0] > one.shape[0]
    assert one[0, 0, 3] == int(255 * 0.55) and one[..., 0].max() == 255
    assert font_size(720) == 16


class FakeClock:
    """A clock that only moves when the pacer sleeps on it (or a frame is said to take time)."""

    def __init__(self):
        self.now = 100.0
        self.naps: list[float] = []

    def __call__(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.naps.append(seconds)
        self.now += seconds


def test_frame_pacer_sleeps_to_each_deadline_and_restarts_after_a_late_frame():
    clock = FakeClock()
    pacer = FramePacer(50.0, clock=clock)                       # 20 ms a frame
    assert pacer.wait(clock.sleep) == 0.0                        # the first frame: at once
    clock.now += 0.005                                           # a 5 ms frame
    assert pacer.wait(clock.sleep) == pytest.approx(0.015)       # sleeps to 100.020
    assert clock.now == pytest.approx(100.020)
    clock.now += 0.026                                           # 6 ms past the next deadline
    assert pacer.wait(clock.sleep) == 0.0 and pacer.deadline == pytest.approx(100.060)
    clock.now += 0.005                                           # back on the schedule
    pacer.wait(clock.sleep)
    assert clock.now == pytest.approx(100.060)
    clock.now += 0.050                                           # more than a whole period late
    assert pacer.wait(clock.sleep) == 0.0 and pacer.deadline == pytest.approx(100.130)

    woken = FakeClock()                                          # woken early (window events)
    pacer = FramePacer(50.0, clock=woken)
    pacer.wait(woken.sleep)
    pacer.wait(lambda s: woken.sleep(min(s, 0.003)))           # an event every 3 ms
    assert woken.now == pytest.approx(100.020) and len(woken.naps) == 7


# ----------------------------------------------------------------------------- offscreen frames

@pytest.fixture
def renderer():
    with Renderer.headless(W, H, palette=Palette(floor_y=0.0, background=KEY_GREEN)) as r:
        yield r


@pytest.mark.gl
def test_known_pose_joints_dancer_colour_background_and_floor(renderer):
    r = renderer
    r.palette = Palette(floor_y=0.0, background=KEY_GREEN)
    r.camera = Camera()
    placed = r.draw([t_pose()], colors=[RED])
    img = r.read_rgb()
    assert img.shape == (H, W, 3) and img.dtype == np.uint8

    # Every joint's projection is a dancer-coloured pixel.
    joints_px = pixel_at(img, to_pixels(r.camera, placed[0], W, H))
    assert (cos_sim(joints_px, RED) > 0.95).all(), joints_px
    assert (joints_px[:, 0] > 40).all()  # lit, not black (the neck sits under the head)

    rows, cols, xz, on_plane = floor_hits(r.camera, W, H, step=3)
    px = np.c_[cols + 0.5, rows + 0.5]
    st = r.palette
    center = np.array([r.camera.target[0], r.camera.target[2]])
    on_floor = on_plane & (np.abs(xz - center) < st.floor_half).all(1)
    clear = ~near_dancers(r.camera, placed, px, W, H, margin_px=25)
    bg = np.round(np.array(KEY_GREEN) * 255)

    # Where the view ray misses the floor and the dancer: exactly the background.
    sky = img[rows[~on_floor & clear], cols[~on_floor & clear]].astype(int)
    assert len(sky) > 1000
    assert np.abs(sky - bg).max() <= 1

    # Near the floor centre, away from the dancer and its shadow: floor colour with grid lines.
    far_from_feet = np.linalg.norm(xz - placed[0][[10, 11], :][:, [0, 2]].mean(0), axis=1) > 1.2
    inner = on_floor & clear & far_from_feet & (np.linalg.norm(xz - center, axis=1) < 0.5 * st.floor_half)
    floor_px = img[rows[inner], cols[inner]].astype(float) / 255
    assert len(floor_px) > 1000
    lo = np.minimum(st.floor, st.grid) - 2 / 255
    hi = np.maximum(st.floor, st.grid) + 2 / 255
    assert ((floor_px >= lo) & (floor_px <= hi)).all()
    assert np.allclose(np.median(floor_px, axis=0), st.floor, atol=2 / 255)
    grid_like = (floor_px.mean(1) > np.mean(st.floor) + 0.5 * (np.mean(st.grid) - np.mean(st.floor)))
    assert 0.005 < grid_like.mean() < 0.3
    assert (np.abs(floor_px * 255 - bg).max(1) > 50).all()


def lit(color, n, eye, point) -> np.ndarray:
    """shaders/lit.frag evaluated here: colour of a surface point with unit normal n."""
    v = (eye - point) / np.linalg.norm(eye - point)
    h = (LIGHT_DIR + v) / np.linalg.norm(LIGHT_DIR + v)
    diffuse = max(n @ LIGHT_DIR, 0.0)
    hemi = 0.5 + 0.5 * n[1]
    spec = max(n @ h, 0.0) ** 32
    rim = (1.0 - max(n @ v, 0.0)) ** 3
    return np.minimum(np.asarray(color) * (0.22 + 0.18 * hemi + 0.6 * diffuse + 0.25 * rim) + 0.1 * spec, 1)


@pytest.mark.gl
def test_bones_and_joints_show_their_lit_front(renderer):
    """Seen from the light's direction, shins and head show their front, lit as lit.frag says.

    The surface facing the camera is then almost fully lit (diffuse ~ 1, no rim); a
    mesh drawn inside out would show its far side instead, about half as bright.
    """
    r = renderer
    r.palette = Palette(floor_y=0.0, background=KEY_GREEN)
    yaw = np.degrees(np.arctan2(LIGHT_DIR[0], LIGHT_DIR[2]))
    pitch = np.degrees(np.arcsin(LIGHT_DIR[1]))
    r.camera = Camera(yaw=yaw, pitch=pitch)
    placed = r.draw([t_pose()], colors=[RED])[0]
    img = r.read_rgb()
    eye = r.camera.eye()
    for knee, ankle in ((4, 7), (5, 8)):
        mid = (placed[knee] + placed[ankle]) / 2
        axis = (placed[ankle] - placed[knee]) / np.linalg.norm(placed[ankle] - placed[knee])
        n = (eye - mid) - ((eye - mid) @ axis) * axis
        got = pixel_at(img, r.camera.project(mid[None], W, H))[0]
        assert np.abs(got - 255 * lit(RED, n / np.linalg.norm(n), eye, mid)).max() < 6
    head = placed[15]
    got = pixel_at(img, r.camera.project(head[None], W, H))[0]
    n = (eye - head) / np.linalg.norm(eye - head)
    assert np.abs(got - 255 * lit(RED, n, eye, head)).max() < 6


@pytest.mark.gl
def test_two_dancers_side_by_side(renderer, data_dir):
    r = renderer
    r.palette = Palette(floor_y=0.0, background=KEY_GREEN)
    r.camera = Camera()
    r.camera.frame_row(2, 2.0, W / H)
    poses = [t_pose(), aist_pose(data_dir)]
    placed = r.draw(poses, colors=[RED, BLUE], offsets=[-1.0, 1.0])
    img = r.read_rgb()
    assert np.allclose(placed[0] - poses[0], [-1.0, 0.0, 0.0])
    assert np.allclose(placed[1] - poses[1], [1.0, 0.0, 0.0])
    left = to_pixels(r.camera, placed[0], W, H)
    right = to_pixels(r.camera, placed[1], W, H)
    assert left[:, 0].max() < right[:, 0].min()
    assert (cos_sim(pixel_at(img, left), RED) > 0.95).all()
    assert (cos_sim(pixel_at(img, right), BLUE) > 0.95).all()
    # The default layout puts them `spacing` apart, centred.
    auto = r.place(poses)
    assert np.allclose(auto[1][0, 0] - poses[1][0, 0] - (auto[0][0, 0] - poses[0][0, 0]), r.palette.spacing)


@pytest.mark.gl
def test_shadow_darkens_the_floor_under_the_dancer_only(renderer):
    r = renderer
    r.camera = Camera(pitch=35.0)
    images = []
    for shadow in (0.0, 0.7):
        r.palette = Palette(floor_y=0.0, background=KEY_GREEN, shadow=shadow)
        placed = r.draw([t_pose()], colors=[RED])
        images.append(r.read_rgb().astype(int))
    plain, shaded = images
    assert (shaded <= plain + 1).all()
    rows, cols, xz, on_plane = floor_hits(r.camera, W, H, step=1)
    px = np.c_[cols + 0.5, rows + 0.5]
    visible_floor = on_plane & ~near_dancers(r.camera, placed, px, W, H, margin_px=6)
    dist = np.linalg.norm(xz - placed[0][0, [0, 2]], axis=1)
    darkening = (plain - shaded)[rows, cols].sum(1)
    assert darkening[visible_floor & (dist < 0.4)].mean() > 20     # dark close to the feet
    assert (darkening[~on_plane | (dist > 1.5)] <= 3).all()         # untouched far away


@pytest.mark.gl
def test_a_dancer_above_the_shadows_reach_casts_none(renderer):
    """A fixed floor 2.5 m under the pose: every joint is above the reach (2 m), nothing is
    darkened, and the frame is the frame without shadows."""
    r = renderer
    r.camera = Camera(pitch=35.0)
    images = []
    for shadow in (0.0, 0.7):
        r.palette = Palette(floor_y=-2.5 + float(t_pose()[:, 1].min()), background=KEY_GREEN, shadow=shadow)
        r.draw([t_pose()], colors=[RED])
        images.append(r.read_rgb().astype(int))
    assert r._shadow_count == 0
    np.testing.assert_array_equal(images[0], images[1])


@pytest.mark.gl
def test_hud_shows_recording_and_beat(renderer):
    r = renderer
    r.palette = Palette(floor_y=0.0)
    r.camera = Camera()
    size = font_size(H)
    margin = size // 2 + 4
    lh = line_height(size)
    beat_xy = (margin + lh // 2, margin + lh // 2)
    rec = np.round(np.array(REC_COLOR) * 255)

    def frame(**kw):
        r.draw([t_pose()], hud=HudState(bpm=120.0, **kw))
        return r.read_rgb().astype(int)

    on, off = frame(recording=True, beat_flash=1.0), frame(recording=False, beat_flash=0.0)
    top_right = (slice(0, margin + lh), slice(W // 2, W))
    assert (np.abs(on[top_right] - rec).max(-1) < 12).sum() > 20
    assert (np.abs(off[top_right] - rec).max(-1) < 12).sum() == 0
    assert on[beat_xy[1], beat_xy[0]].sum() > off[beat_xy[1], beat_xy[0]].sum() + 200
    centre = (slice(H // 4, 3 * H // 4), slice(W // 4, 3 * W // 4))
    white = lambda img: (img[centre].min(-1) > 230).sum()  # noqa: E731 - text pixels
    assert white(frame(show_help=True)) > 100 and white(frame()) == 0


@pytest.mark.gl
def test_resize_and_bad_poses():
    with Renderer.headless(64, 48, palette=Palette(floor_y=0.0)) as r:
        r.draw([t_pose()])
        assert r.read_rgb().shape == (48, 64, 3)
        r.resize(80, 40)
        r.draw([t_pose()])
        assert r.read_rgb().shape == (40, 80, 3)
        with pytest.raises(MidgetError, match="expected"):
            r.draw([np.zeros((23, 3))])
        with pytest.raises(MidgetError, match="NaN"):
            r.draw([np.full((24, 3), np.nan)])
        with pytest.raises(MidgetError, match="colours"):
            r.draw([t_pose()], colors=[RED, BLUE])


@pytest.mark.gl
def test_multisampled_frame_matches_except_at_edges():
    images = []
    for samples in (0, 4):
        with Renderer.headless(W, H, palette=Palette(floor_y=0.0, background=KEY_GREEN), samples=samples) as r:
            placed = r.draw([t_pose()], colors=[RED])
            images.append(r.read_rgb().astype(int))
    single, multi = images
    spine = pixel_at(multi, to_pixels(r.camera, placed[0][[0, 3, 6, 9]], W, H))
    assert (cos_sim(spine, RED) > 0.95).all()
    changed = np.abs(single - multi).max(-1) > 8
    assert 0 < changed.mean() < 0.05  # antialiasing touches edges only


@pytest.mark.gl
def test_floor_follows_the_feet_when_not_fixed():
    with Renderer.headless(32, 32) as r:  # Palette().floor_y is None: the floor tracks the feet
        lifted = t_pose() + [0.0, 0.8, 0.0]
        assert np.isclose(r.place([lifted])[0][:, 1].min(), 0.0)
        # One frame 0.2 m higher: the floor rises by 0.5% of the gap, the dancer leaves it.
        assert np.isclose(r.place([lifted + [0.0, 0.2, 0.0]])[0][:, 1].min(), 0.2 - 0.001)


@pytest.mark.gl
def test_bench_render_reports_each_dancer_count(capsys):
    res = bench_render(seconds=0.2, width=160, height=90, dancer_counts=(1, 2))
    assert set(res) == {1, 2} and all(v["preview"] > 0 and v["readback"] > 0 for v in res.values())
    out = capsys.readouterr().out
    assert "160x90" in out and "2 dancers" in out


# ----------------------------------------------------------------------------- window

def test_no_display_gives_one_line(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(MidgetError) as err:
        Window()
    msg = str(err.value)
    assert "\n" not in msg and "DISPLAY" in msg and "midget render" in msg


def test_unreachable_display_gives_one_line(monkeypatch):
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setenv("DISPLAY", ":4711")
    assert not os.path.exists("/tmp/.X11-unix/X4711")
    with pytest.raises(MidgetError) as err:
        Window()
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith("cannot open the preview window")


@pytest.mark.gl
def test_glfw_window_under_xvfb(xvfb_display, monkeypatch):
    import glfw

    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setenv("DISPLAY", xvfb_display)
    actions: list[str] = []
    with Window(320, 240, on_key=actions.append, samples=0,
                palette=Palette(floor_y=0.0, background=KEY_GREEN)) as win:
        r = win.renderer
        assert (r.width, r.height) == (320, 240)
        for _ in range(3):
            assert win.frame([t_pose()], colors=[RED], hud=HudState(bpm=120.0))
        placed = r.draw([t_pose()], colors=[RED])
        img = win.read_rgb()
        assert (cos_sim(pixel_at(img, to_pixels(r.camera, placed[0], 320, 240)), RED) > 0.95).all()
        assert (img[0, 0].astype(int) == np.round(np.array(KEY_GREEN) * 255)).all()

        for ch in " rn+-ch":
            win._on_char(None, ord(ch))
        win._on_key(None, glfw.KEY_KP_ADD, 0, glfw.PRESS, 0)
        assert actions == ["pause", "record", "new_seed", "temp_up", "temp_down", "camera", "help",
                           "temp_up"]
        assert (r.camera.yaw, r.camera.pitch) == CAMERA_PRESETS[1] and win.show_help

        yaw, distance = r.camera.yaw, r.camera.distance
        win._on_mouse_button(None, glfw.MOUSE_BUTTON_LEFT, glfw.PRESS, 0)
        x, y = glfw.get_cursor_pos(win.handle)
        win._on_cursor(None, x + 100, y)
        win._on_mouse_button(None, glfw.MOUSE_BUTTON_LEFT, glfw.RELEASE, 0)
        win._on_scroll(None, 0.0, 1.0)
        assert np.isclose(r.camera.yaw, (yaw - 30.0) % 360) and np.isclose(r.camera.distance, 0.9 * distance)

        win._on_char(None, ord("f"))  # fullscreen on the 800x600 Xvfb screen
        for _ in range(20):
            win.frame([t_pose()])
            if (r.width, r.height) == (800, 600):
                break
        assert win.fullscreen and (r.width, r.height) == (800, 600)
        win.toggle_fullscreen()
        for _ in range(20):
            win.frame([t_pose()])
            if (r.width, r.height) == (320, 240):
                break
        assert not win.fullscreen and (r.width, r.height) == (320, 240)

        win._on_key(None, glfw.KEY_ESCAPE, 0, glfw.PRESS, 0)
        assert actions[-1] == "quit" and win.should_close()
        assert not win.frame([t_pose()])


def test_window_process_without_display_gives_one_line(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(MidgetError, match="no display"):
        WindowProcess()


def test_window_process_that_cannot_open_gives_its_one_line(monkeypatch):
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setenv("DISPLAY", ":4711")
    with pytest.raises(MidgetError) as err:
        WindowProcess(64, 48)
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith("cannot open the preview window")


@pytest.mark.gl
def test_window_process_draws_paced_frames_and_closes(xvfb_display, monkeypatch):
    import time

    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setenv("DISPLAY", xvfb_display)
    actions: list[str] = []
    with WindowProcess(160, 120, on_key=actions.append, fps=20.0, nice=5, gl_threads=1) as win:
        assert "llvmpipe" in win.renderer_name or win.renderer_name
        start = time.perf_counter()
        for _ in range(6):
            assert win.frame([t_pose()], hud=HudState(bpm=120.0, fps=20.0))
        assert time.perf_counter() - start >= 5 / 20.0        # paced: no faster than the cap
        assert win.frame([])                                  # no dancer yet: an empty floor
    assert win._proc is None and not win.frame([t_pose()]) and actions == []


@pytest.mark.gl
def test_rendering_then_training_in_one_process():
    """Mesa's LLVM is loaded by the first GL context; torch's compiler stack (triton) must
    still load afterwards (it crashed the process before the renderer loaded it first)."""
    import subprocess
    import sys
    code = ("from app.renderer import Renderer\nfrom midget.skeleton import rest_pose\n"
            "r = Renderer.headless(64, 64)\nr.draw([rest_pose()])\nr.read_rgb()\n"
            "import torch\ntorch.optim.Adam([torch.nn.Parameter(torch.zeros(2))])\nprint('ok')\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-500:]
