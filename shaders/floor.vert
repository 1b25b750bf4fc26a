#version 330 core
// The floor: a disc in the y = 0 plane centred under the camera target. Its colour
// fades into the background from 55% of the radius to the rim; the fade is computed
// here, per vertex (the disc has rings where it fades), so the fragment shader only
// writes the interpolated colour: the floor covers about half the frame, and a CPU
// rasteriser pays for every instruction per fragment.

in vec2 in_pos;  // point of the unit disc

uniform mat4 u_view_proj;
uniform vec2 u_center;  // world xz
uniform float u_half;   // radius, metres
uniform vec3 u_floor;
uniform vec3 u_background;

out vec3 v_color;

void main() {
    vec2 xz = u_center + in_pos * u_half;
    v_color = mix(u_floor, u_background, smoothstep(0.55, 1.0, length(in_pos)));
    gl_Position = u_view_proj * vec4(xz.x, 0.0, xz.y, 1.0);
}
