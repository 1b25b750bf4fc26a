#version 330 core
// Floor colour with anti-aliased grid lines, fading into the background towards
// the edge. The light the dancers' shadows leave is already in the framebuffer's
// alpha channel (shadow.frag); the blend state multiplies this colour by it.

in vec2 v_xz;

uniform vec2 u_center;
uniform float u_half;
uniform float u_cell;
uniform vec3 u_floor;
uniform vec3 u_grid;
uniform vec3 u_background;

out vec4 f_color;

void main() {
    vec2 g = v_xz / u_cell;
    vec2 dist = abs(fract(g - 0.5) - 0.5) / max(fwidth(g), vec2(1e-6));
    float line = 1.0 - min(min(dist.x, dist.y), 1.0);
    vec3 color = mix(u_floor, u_grid, line);
    float fade = smoothstep(0.55, 1.0, length(v_xz - u_center) / u_half);
    f_color = vec4(mix(color, u_background, fade), 1.0);
}
