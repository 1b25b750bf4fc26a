#version 330 core
// The floor: one quad in the y = 0 plane, centred under the camera target.

in vec2 in_corner;  // -1..1

uniform mat4 u_view;
uniform mat4 u_proj;
uniform vec2 u_center;  // world xz
uniform float u_half;   // half extent, metres

out vec2 v_xz;  // world xz

void main() {
    v_xz = u_center + in_corner * u_half;
    gl_Position = u_proj * u_view * vec4(v_xz.x, 0.0, v_xz.y, 1.0);
}
