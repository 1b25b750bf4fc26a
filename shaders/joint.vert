#version 330 core
// Instanced joint: a unit sphere scaled to in_radius and moved to in_center.

in vec3 in_pos;
in vec3 in_center;
in float in_radius;
in vec3 in_color;

uniform mat4 u_view;
uniform mat4 u_proj;

out vec3 v_normal;    // view space
out vec3 v_view_pos;  // view space
out vec3 v_color;

void main() {
    vec3 world = in_center + in_pos * in_radius;
    vec4 view_pos = u_view * vec4(world, 1.0);
    v_view_pos = view_pos.xyz;
    v_normal = mat3(u_view) * in_pos;
    v_color = in_color;
    gl_Position = u_proj * view_pos;
}
