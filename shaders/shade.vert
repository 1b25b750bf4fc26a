#version 330 core
// The floor rectangle that the dancers' shadows can reach (u_rect, world xz), so
// that shade.frag touches only the pixels a shadow may darken.

in vec2 in_corner;  // -1..1

uniform mat4 u_view_proj;
uniform vec4 u_rect;  // x min, z min, x max, z max

void main() {
    vec2 xz = mix(u_rect.xy, u_rect.zw, 0.5 * in_corner + 0.5);
    gl_Position = u_view_proj * vec4(xz.x, 0.0, xz.y, 1.0);
}
