#version 330 core
// HUD element: a text texture (first row = top) tinted by u_color, or a solid
// rectangle / disc of u_color.

in vec2 v_uv;

uniform sampler2D u_texture;
uniform int u_mode;  // 0 = texture, 1 = solid rectangle, 2 = solid disc
uniform vec4 u_color;

out vec4 f_color;

void main() {
    if (u_mode == 0) {
        f_color = texture(u_texture, v_uv) * u_color;
    } else if (u_mode == 1) {
        f_color = u_color;
    } else {
        vec2 p = v_uv * 2.0 - 1.0;
        float r = length(p);
        float edge = fwidth(r);
        f_color = vec4(u_color.rgb, u_color.a * (1.0 - smoothstep(1.0 - edge, 1.0, r)));
    }
}
