#version 330 core
// Soft blob shadow of one bone (or joint, with in_a == in_b) cast straight down
// onto the floor (y = 0). The quad covers the segment's footprint grown by the
// blur radius, which widens with height above the floor.

in vec2 in_corner;  // -1..1: x along the segment, y across
in vec3 in_a;
in vec3 in_b;
in float in_radius;

uniform mat4 u_view_proj;
uniform float u_blur;  // blur radius growth per metre of height
uniform float u_soft;  // blur radius of a segment lying on the floor, beyond its own radius

out vec2 v_xz;
flat out vec2 v_a;
flat out vec2 v_b;
flat out float v_inner;
flat out float v_outer;
flat out float v_height;

void main() {
    vec2 a = in_a.xz;
    vec2 b = in_b.xz;
    float height = max(min(in_a.y, in_b.y), 0.0);
    float outer = in_radius + u_soft + u_blur * height;
    vec2 along = b - a;
    float len = length(along);
    vec2 dir = len > 1e-6 ? along / len : vec2(1.0, 0.0);
    vec2 across = vec2(-dir.y, dir.x);
    vec2 mid = 0.5 * (a + b);
    v_xz = mid + dir * in_corner.x * (0.5 * len + outer) + across * in_corner.y * outer;
    v_a = a;
    v_b = b;
    v_inner = 0.5 * in_radius;
    v_outer = outer;
    v_height = height;
    gl_Position = u_view_proj * vec4(v_xz.x, 0.0, v_xz.y, 1.0);
}
