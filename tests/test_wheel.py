"""The wheel ships the GLSL shaders, and an installed copy of the renderer finds them.

The project sources are copied to a temporary directory (so the build leaves
nothing in the checkout), built with `pip wheel`, and installed with
`pip install --target` into another one; a fresh interpreter with only that
target ahead of the virtual environment then loads the shaders from there.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile

import pytest

from app.renderer import SHADER_FILES

ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(wheel path, install target) of a wheel built from a copy of the sources."""
    base = tmp_path_factory.mktemp("wheel")
    src = base / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info", "*.pyc")
    for pkg in ("midget", "app", "shaders"):
        shutil.copytree(ROOT / pkg, src / pkg, ignore=ignore)
    dist = base / "dist"
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run([*pip, "wheel", "--no-deps", "--no-build-isolation", "-w", str(dist), str(src)],
                   check=True, cwd=base, capture_output=True)
    wheel = next(dist.glob("midget_live-*.whl"))
    target = base / "site"
    subprocess.run([*pip, "install", "--no-deps", "--no-index", "--target", str(target), str(wheel)],
                   check=True, cwd=base, capture_output=True)
    return wheel, target


def run_installed(target, code: str) -> dict:
    """Run code in a fresh interpreter that imports the project from `target`; returns its JSON."""
    env = dict(os.environ, PYTHONPATH=str(target))
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=target.parent,
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_wheel_contains_every_shader(installed):
    wheel, _ = installed
    names = set(zipfile.ZipFile(wheel).namelist())
    for name in SHADER_FILES:
        assert f"shaders/{name}" in names
    assert "shaders/__init__.py" in names
    assert SHADER_FILES == tuple(sorted(p.name for p in (ROOT / "shaders").iterdir()
                                        if p.suffix in (".vert", ".frag", ".glsl")))


@pytest.mark.slow
@pytest.mark.gl
def test_installed_renderer_finds_and_uses_its_shaders(installed):
    _, target = installed
    got = run_installed(target, (
        "import json, shaders, app.renderer as r\n"
        "from midget.skeleton import rest_pose\n"
        "p = rest_pose(); p[:, 1] -= p[:, 1].min()\n"
        "with r.Renderer.headless(96, 64, palette=r.Palette(floor_y=0.0)) as ren:\n"
        "    placed = ren.draw([p], colors=[(1.0, 0.0, 0.0)])\n"
        "    img = ren.read_rgb()\n"
        "    x, y = ren.camera.project(placed[0][6], 96, 64).astype(int)\n"
        "print(json.dumps({'pkg': shaders.__file__, 'renderer': r.__file__,\n"
        "  'paths': [str(r.shader_path(n)) for n in r.SHADER_FILES],\n"
        "  'sizes': [len(r.shader_source(n)) for n in r.SHADER_FILES],\n"
        "  'pixel': img[y, x].tolist()}))\n"))
    assert got["pkg"].startswith(str(target)) and got["renderer"].startswith(str(target))
    assert all(p.startswith(str(target / "shaders")) for p in got["paths"])
    assert got["sizes"] == [len((ROOT / "shaders" / n).read_text()) for n in SHADER_FILES]
    red, green, blue = got["pixel"]  # the spine of a red dancer, drawn by the installed shaders
    assert red > 100 and green < 60 and blue < 60
