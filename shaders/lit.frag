#version 330 core
// Simple lighting for the dancer: ambient + hemisphere + one directional light,
// a small specular highlight and a rim term that keeps silhouettes readable on
// dark backgrounds. The powers are written as products: the same values, and
// much cheaper than pow() on a CPU rasteriser.

in vec3 v_normal;
in vec3 v_view_pos;
in vec3 v_color;

uniform vec3 u_light_dir;  // view space, unit, pointing towards the light
uniform vec3 u_up;         // view space, unit, world up

out vec4 f_color;

void main() {
    vec3 n = normalize(v_normal);
    vec3 v = normalize(-v_view_pos);
    float diffuse = max(dot(n, u_light_dir), 0.0);
    float hemi = 0.5 + 0.5 * dot(n, u_up);
    vec3 h = normalize(u_light_dir + v);
    float s = max(dot(n, h), 0.0);
    s *= s; s *= s; s *= s; s *= s; s *= s;  // ^32
    float e = 1.0 - max(dot(n, v), 0.0);
    float rim = e * e * e;
    vec3 color = v_color * (0.22 + 0.18 * hemi + 0.6 * diffuse + 0.25 * rim) + vec3(0.1 * s);
    f_color = vec4(min(color, vec3(1.0)), 1.0);
}
