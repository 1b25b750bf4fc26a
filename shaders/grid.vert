#version 330 core
// Grid lines over the floor, one instance per piece of a line: lines run along z at
// x = k * u_cell and along x at z = k * u_cell, each a chord of the floor disc cut
// into u_pieces pieces (so the fade towards the rim follows the line). Each piece
// becomes a quad two pixels wide in screen space; v_across runs from -1 to 1 across
// it, which grid.frag turns into anti-aliased coverage. Each piece is first cut to
// the view, so its screen positions stay finite and its direction valid.

in vec2 in_corner;  // x: 0 or 1 along the piece, y: -1 or 1 across

uniform mat4 u_view_proj;
uniform vec2 u_center;   // world xz of the floor centre
uniform float u_half;    // floor radius, metres
uniform float u_cell;    // grid spacing, metres
uniform int u_lines;     // lines per direction
uniform int u_pieces;    // pieces per line
uniform vec2 u_screen;   // framebuffer size, pixels
uniform vec3 u_grid;
uniform vec3 u_background;

out vec3 v_color;
noperspective out float v_across;

const float NEAR_W = 1e-3;  // clip w below which a point counts as behind the camera
const float MARGIN = 1.05;  // the view grown by 5%, so lines end beyond the frame's edges
const vec2 PLANES[4] = vec2[4](vec2(1.0, 0.0), vec2(-1.0, 0.0), vec2(0.0, 1.0), vec2(0.0, -1.0));

void main() {
    int piece = gl_InstanceID % u_pieces;
    int line = (gl_InstanceID / u_pieces) % u_lines;
    int axis = gl_InstanceID / (u_pieces * u_lines);  // 0: line of constant x, 1: constant z
    vec2 c = axis == 0 ? u_center : u_center.yx;      // (across, along) coordinates of the centre
    float u = (ceil((c.x - u_half) / u_cell) + float(line)) * u_cell;
    float du = u - c.x;
    float chord = sqrt(max(u_half * u_half - du * du, 0.0));
    float v0 = c.y - chord + 2.0 * chord * float(piece) / float(u_pieces);
    float v1 = v0 + 2.0 * chord / float(u_pieces);
    vec2 a = axis == 0 ? vec2(u, v0) : vec2(v0, u);
    vec2 b = axis == 0 ? vec2(u, v1) : vec2(v1, u);

    vec4 ca = u_view_proj * vec4(a.x, 0.0, a.y, 1.0);
    vec4 cb = u_view_proj * vec4(b.x, 0.0, b.y, 1.0);
    // Keep the part of the piece inside the view grown by 5% (Liang-Barsky in clip
    // space): a point near or behind the camera would project arbitrarily far away.
    vec4 d = cb - ca;
    float t0 = 0.0;
    float t1 = 1.0;
    bool outside = abs(du) >= u_half;
    for (int i = 0; i < 5; i++) {
        vec4 plane = i == 0 ? vec4(0.0, 0.0, 0.0, 1.0) : vec4(PLANES[i - 1], 0.0, MARGIN);
        float fa = dot(plane, ca) - (i == 0 ? NEAR_W : 0.0);
        float fd = dot(plane, d);
        if (abs(fd) < 1e-12) {
            outside = outside || fa < 0.0;
        } else if (fd > 0.0) {
            t0 = max(t0, -fa / fd);
        } else {
            t1 = min(t1, -fa / fd);
        }
    }
    if (outside || t0 >= t1) {
        gl_Position = vec4(2.0, 2.0, 2.0, 1.0);  // nothing of this piece is in view
        v_color = u_background;
        v_across = 1.0;
        return;
    }
    // Clip coordinates are affine in the world point: the world point moves alike.
    vec2 a0 = mix(a, b, t0);
    b = mix(a, b, t1);
    a = a0;
    cb = ca + d * t1;
    ca = ca + d * t0;
    vec2 sa = ca.xy / ca.w * u_screen;
    vec2 sb = cb.xy / cb.w * u_screen;
    vec2 dir = sb - sa;
    float len = length(dir);
    dir = len > 1e-6 ? dir / len : vec2(1.0, 0.0);
    vec2 normal = vec2(-dir.y, dir.x);

    vec4 clip = in_corner.x < 0.5 ? ca : cb;
    vec2 xz = in_corner.x < 0.5 ? a : b;
    float fade = smoothstep(0.55, 1.0, length(xz - u_center) / u_half);
    v_color = mix(u_grid, u_background, fade);
    v_across = in_corner.y;
    // One pixel either side (NDC spans 2 over u_screen pixels), given with w = 1: the
    // quad lives in screen space, so the clipper's interpolation of v_across stays
    // linear in screen space (and v_color over a piece is close enough to linear).
    gl_Position = vec4(clip.xy / clip.w + normal * in_corner.y * 2.0 / u_screen, 0.0, 1.0);
}
