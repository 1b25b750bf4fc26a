#version 330 core
// An avatar's skinned mesh (linear-blend skinning), one instance per dancer. Each vertex
// blends the skinning matrices of up to four slots (the humanoid bones it moves with),
// read from u_skin: row = dancer (gl_InstanceID), texels 4s .. 4s+3 = the columns of slot
// s's 4x4 matrix (bind pose -> posed, world space).

in vec3 in_pos;      // bind pose, world space
in vec3 in_normal;
in vec2 in_uv;
in vec4 in_color;    // COLOR_0 (white when the file has none)
in vec4 in_slots;    // four slot indices
in vec4 in_weights;  // their weights, summing to 1

uniform sampler2D u_skin;
uniform mat4 u_view;
uniform mat4 u_proj;
uniform vec4 u_uv;   // KHR_texture_transform: offset (xy), scale (zw)

out vec3 v_normal;    // view space
out vec3 v_view_pos;  // view space
out vec2 v_uv;
out vec4 v_color;

mat4 slot(float s) {
    int x = 4 * int(s + 0.5);
    int y = gl_InstanceID;
    return mat4(texelFetch(u_skin, ivec2(x, y), 0), texelFetch(u_skin, ivec2(x + 1, y), 0),
                texelFetch(u_skin, ivec2(x + 2, y), 0), texelFetch(u_skin, ivec2(x + 3, y), 0));
}

void main() {
    mat4 m = in_weights.x * slot(in_slots.x) + in_weights.y * slot(in_slots.y)
           + in_weights.z * slot(in_slots.z) + in_weights.w * slot(in_slots.w);
    vec4 view_pos = u_view * (m * vec4(in_pos, 1.0));
    v_view_pos = view_pos.xyz;
    v_normal = mat3(u_view) * (mat3(m) * in_normal);
    v_uv = in_uv * u_uv.zw + u_uv.xy;
    v_color = in_color;
    gl_Position = u_proj * view_pos;
}
