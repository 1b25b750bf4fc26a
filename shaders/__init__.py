"""GLSL sources for app/renderer.py, shipped inside the wheel."""
