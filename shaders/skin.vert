#version 330 core
// Head vertex shader shared by the pre-integrated skin, the eye and part materials and the
// Lambert + Phong mode (unused outputs are dropped by the compiler).
// The model matrix is a rigid motion (rotation about the framing centre), so mat3(u_model)
// transforms normals without an inverse transpose.

uniform mat4 u_model;
uniform mat4 u_view;
uniform mat4 u_proj;

in vec3 in_position;
in vec3 in_normal;
in float in_curvature;   // 1 / mesh units, per vertex (animator.curvature)
in vec2 in_uv;
in vec3 in_color;        // linear per-vertex albedo (used when USE_VERTEX_COLOR)
in vec4 in_material;     // (translucency, roughness, specular scale, ambient visibility) per vertex (MATERIALS)

out vec3 v_world;
out vec3 v_object;
out vec4 v_material;
out vec3 v_normal;
out float v_curvature;
out vec2 v_uv;
out vec3 v_color;

void main() {
    vec4 world = u_model * vec4(in_position, 1.0);
    v_world = world.xyz;
    v_normal = mat3(u_model) * in_normal;
    v_curvature = in_curvature;
    v_uv = in_uv;
    v_color = in_color;
    v_object = in_position;
    v_material = in_material;
    gl_Position = u_proj * u_view * world;
}
