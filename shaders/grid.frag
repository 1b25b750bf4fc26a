#version 330 core
// A grid line: its colour with coverage falling linearly from the centre line to
// zero one pixel away, blended over the floor.

in vec3 v_color;
noperspective in float v_across;

out vec4 f_color;

void main() {
    f_color = vec4(v_color, 1.0 - abs(v_across));
}
