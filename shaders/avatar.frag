#version 330 core
// An avatar's material: base colour factor x vertex colour x base colour texture (glTF's
// baseColor), MASK materials cut at their alpha cutoff, unlit ones (KHR_materials_unlit)
// shown as that colour, lit ones with the dancers' lighting (shaders/lit.frag's terms).

in vec3 v_normal;
in vec3 v_view_pos;
in vec2 v_uv;
in vec4 v_color;

uniform sampler2D u_tex;    // the base colour texture (a white texel when there is none)
uniform vec4 u_base;        // base colour factor
uniform float u_cutoff;     // discard below this alpha (MASK); negative: never
uniform int u_unlit;
uniform vec3 u_light_dir;   // view space, unit, towards the light
uniform vec3 u_up;          // view space, unit, world up

out vec4 f_color;

void main() {
    vec4 base = u_base * v_color * texture(u_tex, v_uv);
    if (base.a < u_cutoff) discard;
    vec3 color = base.rgb;
    if (u_unlit == 0) {
        vec3 n = normalize(v_normal);
        if (!gl_FrontFacing) n = -n;   // the inside of a double-sided surface
        vec3 v = normalize(-v_view_pos);
        float diffuse = max(dot(n, u_light_dir), 0.0);
        float hemi = 0.5 + 0.5 * dot(n, u_up);
        vec3 h = normalize(u_light_dir + v);
        float s = max(dot(n, h), 0.0);
        s *= s; s *= s; s *= s; s *= s; s *= s;  // ^32
        float e = 1.0 - max(dot(n, v), 0.0);
        float rim = e * e * e;
        color = base.rgb * (0.22 + 0.18 * hemi + 0.6 * diffuse + 0.25 * rim) + vec3(0.1 * s);
    }
    f_color = vec4(min(color, vec3(1.0)), base.a);
}
