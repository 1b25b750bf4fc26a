#version 330 core
// Light left at this floor point, into the (half resolution) light target: the
// shadow darkness falls off smoothly with the distance from the segment's footprint
// and with the segment's height, and fades out with the floor towards its edge.
// Blended with MIN, so overlapping blobs never darken more than the darkest one;
// shade.frag then multiplies the floor by this light.

in vec2 v_xz;
flat in vec2 v_a;
flat in vec2 v_b;
flat in float v_inner;
flat in float v_outer;
flat in float v_height;

uniform vec2 u_center;
uniform float u_half;
uniform float u_strength;
uniform float u_reach;  // height at which a shadow vanishes, metres

out vec4 f_light;

void main() {
    vec2 ab = v_b - v_a;
    float t = clamp(dot(v_xz - v_a, ab) / max(dot(ab, ab), 1e-12), 0.0, 1.0);
    float d = length(v_xz - (v_a + ab * t));
    float falloff = 1.0 - smoothstep(v_inner, v_outer, d);
    float lift = clamp(1.0 - v_height / u_reach, 0.0, 1.0);
    float floor_left = 1.0 - smoothstep(0.55, 1.0, length(v_xz - u_center) / u_half);
    f_light = vec4(1.0 - u_strength * falloff * lift * floor_left);
}
