#version 330 core
// Instanced bone: a unit cylinder (x = cos, y = 0..1 along the bone, z = sin)
// stretched from in_a to in_b with radius in_radius.

in vec3 in_pos;
in vec3 in_a;
in vec3 in_b;
in float in_radius;
in vec3 in_color;

uniform mat4 u_view;
uniform mat4 u_proj;

out vec3 v_normal;    // view space
out vec3 v_view_pos;  // view space
out vec3 v_color;

void main() {
    vec3 axis = in_b - in_a;
    float len = length(axis);
    vec3 d = len > 1e-6 ? axis / len : vec3(0.0, 1.0, 0.0);
    vec3 helper = abs(d.y) < 0.99 ? vec3(0.0, 1.0, 0.0) : vec3(1.0, 0.0, 0.0);
    vec3 u = normalize(cross(d, helper));
    vec3 w = cross(u, d);  // (u, d, w) right-handed: the mesh keeps its winding
    vec3 radial = u * in_pos.x + w * in_pos.z;
    vec3 world = in_a + axis * in_pos.y + radial * in_radius;
    vec4 view_pos = u_view * vec4(world, 1.0);
    v_view_pos = view_pos.xyz;
    v_normal = mat3(u_view) * radial;
    v_color = in_color;
    gl_Position = u_proj * view_pos;
}
