#version 330 core
// HUD quad placed in pixel coordinates (origin top-left, y down).

in vec2 in_corner;  // 0..1, (0, 0) = top-left

uniform vec4 u_rect;    // x, y, width, height in pixels
uniform vec2 u_screen;  // framebuffer size in pixels

out vec2 v_uv;

void main() {
    vec2 p = u_rect.xy + in_corner * u_rect.zw;
    v_uv = in_corner;
    gl_Position = vec4(2.0 * p.x / u_screen.x - 1.0, 1.0 - 2.0 * p.y / u_screen.y, 0.0, 1.0);
}
