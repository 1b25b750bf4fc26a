#version 330 core
// Darken the floor and grid already drawn by the light the shadows left (shadow.frag,
// drawn at half resolution, filtered bilinearly here); the blend state multiplies
// the framebuffer colour by this output and keeps its alpha.

uniform sampler2D u_light;
uniform vec2 u_screen;  // framebuffer size, pixels

out vec4 f_color;

void main() {
    f_color = vec4(texture(u_light, gl_FragCoord.xy / u_screen).rrr, 1.0);
}
