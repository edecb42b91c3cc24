#version 330 core
// Skin fragment shader.  SKIN_MODE 1: pre-integrated skin (Penner & Borshukov 2011) diffuse from a
// LUT indexed by (N.L, curvature), plus Kelemen/Szirmay-Kalos specular with a Beckmann LUT and
// Schlick Fresnel F0 = 0.028 (d'Eon & Luebke, GPU Gems 3 ch. 14).  SKIN_MODE 0: Lambert diffuse
// plus Phong specular, for the side-by-side of the paper's Fig. 8.
// All lighting is in linear RGB; the output is encoded to sRGB here (the framebuffer is plain
// RGBA8, so the encoding is explicit rather than relying on GL_FRAMEBUFFER_SRGB).
//
// The renderer compiles one program per feature set, prepending these defines after #version
// (a software rasteriser such as llvmpipe evaluates both sides of a uniform branch, texture
// fetches included, so unused features must not be in the program):
//   SKIN_MODE          1: pre-integrated skin, 0: Lambert + Phong
//   USE_TEXTURE        1: multiply the albedo by u_albedo_tex
//   USE_VERTEX_COLOR   1: per-vertex albedo (eyes, teeth ...) instead of u_albedo
//   PIXEL_CURVATURE    1: curvature per pixel from derivatives instead of per vertex
#ifndef SKIN_MODE
#define SKIN_MODE 1
#endif
#ifndef USE_TEXTURE
#define USE_TEXTURE 0
#endif
#ifndef USE_VERTEX_COLOR
#define USE_VERTEX_COLOR 0
#endif
#ifndef PIXEL_CURVATURE
#define PIXEL_CURVATURE 0
#endif

in vec3 v_world;
in vec3 v_normal;
in float v_curvature;
in vec2 v_uv;
in vec3 v_color;

out vec4 frag_color;

uniform vec3 u_camera;             // eye position, world
uniform vec3 u_light_dir;          // unit vector towards the light, world
uniform vec3 u_light_color;        // linear
uniform vec3 u_ambient;            // linear
uniform vec3 u_albedo;             // linear
uniform sampler2D u_albedo_tex;    // sRGB-encoded albedo
uniform sampler2D u_diffuse_lut;   // RGB, u = N.L * 0.5 + 0.5, v = curvature * r_min
uniform sampler2D u_beckmann_lut;  // 0.5 * P_H^0.1, u = N.H, v = (m - m_min) / (1 - m_min)
uniform vec2 u_diffuse_lut_size;   // (columns, rows)
uniform vec2 u_beckmann_lut_size;
uniform float u_curvature_scale;   // curvature (1 / mesh units) -> LUT v
uniform float u_roughness;         // Beckmann m
uniform float u_m_min;
uniform float u_specular;          // rho_s of the skin specular
uniform float u_phong_specular;
uniform float u_phong_shininess;
uniform float u_exposure;

vec3 srgb_encode(vec3 c) {
    // 1.055 c^(1/2.4) - 0.055 from three square roots (Taylor's fit): within 0.25 of an 8-bit
    // level over the curved part, and a software rasteriser's pow costs a tenth of the frame
    c = clamp(c, 0.0, 1.0);
    vec3 s1 = sqrt(c);
    vec3 s2 = sqrt(s1);
    vec3 s3 = sqrt(s2);
    vec3 curved = 0.662002687 * s1 + 0.684122060 * s2 - 0.323583601 * s3 - 0.0225411470 * c;
    return mix(12.92 * c, curved, step(0.0031308, c));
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
    float b2 = base * base;
    float e = b2 * b2 * base;
    return e + F0 * (1.0 - e);
}

float ks_specular(vec3 N, vec3 L, vec3 V) {
    float ndotl = dot(N, L);
    if (ndotl <= 0.0) return 0.0;
    vec3 h = L + V;                       // unnormalised half vector: |h|^2 = 4 cos^2(half angle)
    vec3 H = normalize(h);
    float ndoth = max(dot(N, H), 0.0);
    float v = (u_roughness - u_m_min) / (1.0 - u_m_min);
    float p1 = 2.0 * texture(u_beckmann_lut, lut_coord(vec2(ndoth, v), u_beckmann_lut_size)).r;
    float p2 = p1 * p1;
    float p4 = p2 * p2;
    float ph = p4 * p4 * p2;              // (2 t)^10 undoes the table's encoding t = 0.5 P^0.1
    float F = fresnel_schlick(H, V, 0.028);
    return ndotl * u_specular * max(ph * F / dot(h, h), 0.0);
}

void main() {
    vec3 N = normalize(v_normal);
    if (!gl_FrontFacing) N = -N;          // open meshes (neck, mouth) show their inside
    vec3 L = normalize(u_light_dir);
    vec3 V = normalize(u_camera - v_world);
#if USE_VERTEX_COLOR
    vec3 albedo = v_color;
#else
    vec3 albedo = u_albedo;
#endif
#if USE_TEXTURE
    albedo *= srgb_decode(texture(u_albedo_tex, v_uv).rgb);
#endif

    vec3 color;
    float ndotl = dot(N, L);
#if SKIN_MODE
#if PIXEL_CURVATURE
    // Penner's per-pixel estimate |dN| / |dP| from screen-space derivatives
    float curvature = length(fwidth(v_normal)) / max(length(fwidth(v_world)), 1e-8);
#else
    float curvature = v_curvature;
#endif
    vec2 t = vec2(ndotl * 0.5 + 0.5, curvature * u_curvature_scale);
    vec3 diffuse = texture(u_diffuse_lut, lut_coord(t, u_diffuse_lut_size)).rgb;
    color = albedo * (diffuse * u_light_color + u_ambient) + ks_specular(N, L, V) * u_light_color;
#else
    float lambert = max(ndotl, 0.0);
    vec3 R = reflect(-L, N);
    float phong = ndotl > 0.0 ? pow(max(dot(R, V), 0.0), u_phong_shininess) : 0.0;
    color = albedo * (lambert * u_light_color + u_ambient) + u_phong_specular * phong * u_light_color;
#endif
    frag_color = vec4(srgb_encode(color * u_exposure), 1.0);
}
