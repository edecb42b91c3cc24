#version 330 core
// Skin fragment shader.  u_mode 0: pre-integrated skin (Penner & Borshukov 2011) diffuse from a
// LUT indexed by (N.L, curvature), plus Kelemen/Szirmay-Kalos specular with a Beckmann LUT and
// Schlick Fresnel F0 = 0.028 (d'Eon & Luebke, GPU Gems 3 ch. 14).  u_mode 1: Lambert diffuse
// plus Phong specular, for the side-by-side of the paper's Fig. 8.
// All lighting is in linear RGB; the output is encoded to sRGB here (the framebuffer is plain
// RGBA8, so the encoding is explicit rather than relying on GL_FRAMEBUFFER_SRGB).

in vec3 v_world;
in vec3 v_normal;
in float v_curvature;
in vec2 v_uv;
in vec3 v_color;

out vec4 frag_color;

uniform int u_mode;                // 0 skin, 1 Lambert + Phong
uniform vec3 u_camera;             // eye position, world
uniform vec3 u_light_dir;          // unit vector towards the light, world
uniform vec3 u_light_color;        // linear
uniform vec3 u_ambient;            // linear
uniform vec3 u_albedo;             // linear
uniform bool u_use_texture;
uniform bool u_use_vertex_color;   // per-vertex albedo (eyes, teeth ...) instead of u_albedo
uniform sampler2D u_albedo_tex;    // sRGB-encoded albedo
uniform sampler2D u_diffuse_lut;   // RGB, u = N.L * 0.5 + 0.5, v = curvature * r_min
uniform sampler2D u_beckmann_lut;  // 0.5 * P_H^0.1, u = N.H, v = (m - m_min) / (1 - m_min)
uniform vec2 u_diffuse_lut_size;   // (columns, rows)
uniform vec2 u_beckmann_lut_size;
uniform float u_curvature_scale;   // curvature (1 / mesh units) -> LUT v
uniform int u_curvature_source;    // 0 per vertex, 1 per pixel from derivatives
uniform float u_roughness;         // Beckmann m
uniform float u_m_min;
uniform float u_specular;          // rho_s of the skin specular
uniform float u_phong_specular;
uniform float u_phong_shininess;
uniform float u_exposure;

vec3 srgb_encode(vec3 c) {
    c = clamp(c, 0.0, 1.0);
    return mix(12.92 * c, 1.055 * pow(c, vec3(1.0 / 2.4)) - 0.055, step(0.0031308, c));
}

vec3 srgb_decode(vec3 c) {
    return mix(c / 12.92, pow((c + 0.055) / 1.055, vec3(2.4)), step(0.04045, c));
}

// The LUTs hold samples on their edges (t = 0 and t = 1 are exact); map to texel centres.
vec2 lut_coord(vec2 t, vec2 size) {
    return (clamp(t, 0.0, 1.0) * (size - 1.0) + 0.5) / size;
}

float fresnel_schlick(vec3 H, vec3 V, float F0) {
    float base = 1.0 - max(dot(V, H), 0.0);
    float e = pow(base, 5.0);
    return e + F0 * (1.0 - e);
}

float ks_specular(vec3 N, vec3 L, vec3 V) {
    float ndotl = dot(N, L);
    if (ndotl <= 0.0) return 0.0;
    vec3 h = L + V;                       // unnormalised half vector: |h|^2 = 4 cos^2(half angle)
    vec3 H = normalize(h);
    float ndoth = max(dot(N, H), 0.0);
    float v = (u_roughness - u_m_min) / (1.0 - u_m_min);
    float ph = pow(2.0 * texture(u_beckmann_lut, lut_coord(vec2(ndoth, v), u_beckmann_lut_size)).r, 10.0);
    float F = fresnel_schlick(H, V, 0.028);
    return ndotl * u_specular * max(ph * F / dot(h, h), 0.0);
}

void main() {
    vec3 N = normalize(v_normal);
    if (!gl_FrontFacing) N = -N;          // open meshes (neck, mouth) show their inside
    vec3 L = normalize(u_light_dir);
    vec3 V = normalize(u_camera - v_world);
    vec3 albedo = u_use_vertex_color ? v_color : u_albedo;
    if (u_use_texture) albedo *= srgb_decode(texture(u_albedo_tex, v_uv).rgb);

    vec3 color;
    float ndotl = dot(N, L);
    if (u_mode == 0) {
        float curvature = v_curvature;
        if (u_curvature_source == 1) {
            // Penner's per-pixel estimate |dN| / |dP| from screen-space derivatives
            curvature = length(fwidth(v_normal)) / max(length(fwidth(v_world)), 1e-8);
        }
        vec2 t = vec2(ndotl * 0.5 + 0.5, curvature * u_curvature_scale);
        vec3 diffuse = texture(u_diffuse_lut, lut_coord(t, u_diffuse_lut_size)).rgb;
        color = albedo * (diffuse * u_light_color + u_ambient) + ks_specular(N, L, V) * u_light_color;
    } else {
        float lambert = max(ndotl, 0.0);
        vec3 R = reflect(-L, N);
        float phong = ndotl > 0.0 ? pow(max(dot(R, V), 0.0), u_phong_shininess) : 0.0;
        color = albedo * (lambert * u_light_color + u_ambient) + u_phong_specular * phong * u_light_color;
    }
    frag_color = vec4(srgb_encode(color * u_exposure), 1.0);
}
