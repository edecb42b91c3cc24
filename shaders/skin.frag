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
//   MATERIALS          1: per-vertex material (v_material: translucency, roughness, specular
//                         scale, ambient visibility) on top of the per-vertex albedo
//                         (animator.render.materials)
//   MATERIAL_KIND      0: skin (pre-integrated, or Lambert + Phong with SKIN_MODE 0), 1: eye (sclera / iris / pupil / cornea, no skin
//                         LUT), 2: other parts (teeth, tongue, lashes: wrapped diffuse)
//   SHADOWS            1: key-light shadow map of a depth-compare sampler (bilinear 2x2 per tap)
//   SHADOW_TAPS        1, 4 or 9 PCF taps
//   SH_AMBIENT         1: ambient from 9 spherical-harmonic irradiance coefficients (u_sh)
//   TONEMAP            1: filmic tone curve (ACES fit) after the exposure; 0: clip
//   DETAIL             1: tiling pore / wrinkle normal + roughness map, projected along the dominant mesh axis
//   USE_NORMAL_MAP     1: tangent-space normal map through the UVs (a custom head's), tangent
//                         frame from screen-space derivatives (Schueler 2013)
//   USE_ROUGHNESS_MAP  1: roughness map through the UVs (r: Beckmann m, replaces u_roughness)
//   NECK_FADE          1: the lowest part of the mesh (a bust's cut neck) fades into u_background
// MATERIAL_KIND 3 is the lashes: kind 2's shading, drawn as blended thin strands.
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
#ifndef MATERIALS
#define MATERIALS 0
#endif
#ifndef NECK_FADE
#define NECK_FADE 0
#endif
#ifndef MATERIAL_KIND
#define MATERIAL_KIND 0
#endif
#ifndef SHADOWS
#define SHADOWS 0
#endif
#ifndef SHADOW_TAPS
#define SHADOW_TAPS 9
#endif
#ifndef SH_AMBIENT
#define SH_AMBIENT 0
#endif
#ifndef TONEMAP
#define TONEMAP 0
#endif
#ifndef DETAIL
#define DETAIL 0
#endif
#ifndef USE_NORMAL_MAP
#define USE_NORMAL_MAP 0
#endif
#ifndef USE_ROUGHNESS_MAP
#define USE_ROUGHNESS_MAP 0
#endif

in vec3 v_world;
in vec3 v_normal;
in float v_curvature;
in vec2 v_uv;
in vec3 v_color;
in vec3 v_object;
in vec4 v_material;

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
#if SHADOW_TAPS >= 4
uniform sampler2DShadow u_shadow_map; // key light depth, compare mode
#else
uniform sampler2D u_shadow_map;    // key light depth, plain texels (compared here)
#endif
uniform vec2 u_shadow_texel;       // 1 / shadow map size
uniform float u_shadow_bias;       // depth bias (shadow map depth units)
uniform float u_shadow_normal_offset; // world units along the normal
uniform mat4 u_light_vp;           // world -> shadow map clip space
uniform vec3 u_sh[9];              // irradiance SH coefficients (already convolved), linear
uniform sampler2D u_detail;        // rg: normal xy * 0.5 + 0.5, b: roughness multiplier * 0.5
uniform float u_detail_scale;      // tiles per mesh unit
uniform float u_detail_strength;   // normal perturbation strength
uniform vec3 u_eye_center[2];      // eyeball centres in mesh space (x > 0 first)
uniform float u_eye_radius;
uniform vec3 u_iris_color;         // linear
uniform float u_iris_size;         // sin of the iris's angular radius seen from the eye centre
uniform float u_pupil_size;        // likewise for the pupil
uniform mat3 u_model_rot;          // mesh -> world rotation
uniform sampler2D u_normal_map;    // tangent-space normal * 0.5 + 0.5
uniform sampler2D u_roughness_map; // r: Beckmann roughness (replaces u_roughness)
uniform vec2 u_fade_y;             // realistic look: rest heights where the cut neck is gone / starts to fade
uniform vec3 u_background;         // sRGB colour the frame was cleared to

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

float shadow_factor(vec3 N, vec3 L) {
#if SHADOWS
    // normal offset: look the depth up a little off the surface, so that a surface does not
    // shadow itself where the map's texels and the PCF footprint slope across it
    vec4 q = u_light_vp * vec4(v_world + N * u_shadow_normal_offset, 1.0);
    vec3 p = q.xyz / q.w * 0.5 + 0.5;
    if (p.x <= 0.0 || p.x >= 1.0 || p.y <= 0.0 || p.y >= 1.0) return 1.0;
    float slope = clamp(1.0 - max(dot(N, L), 0.0), 0.0, 1.0);
    float ref = p.z - u_shadow_bias * (1.0 + 3.0 * slope);
#if SHADOW_TAPS >= 9
    float sum = 0.0;
    // 3x3 taps, each a bilinear 2x2 depth comparison: a 4-texel-wide soft edge
    for (int i = -1; i <= 1; ++i)
        for (int j = -1; j <= 1; ++j)
            sum += texture(u_shadow_map, vec3(p.xy + vec2(i, j) * u_shadow_texel * 1.5, ref));
    return sum / 9.0;
#elif SHADOW_TAPS >= 4
    vec2 o = u_shadow_texel * 0.75;
    return 0.25 * (texture(u_shadow_map, vec3(p.xy + vec2(-o.x, -o.y), ref))
                 + texture(u_shadow_map, vec3(p.xy + vec2(o.x, -o.y), ref))
                 + texture(u_shadow_map, vec3(p.xy + vec2(-o.x, o.y), ref))
                 + texture(u_shadow_map, vec3(p.xy + vec2(o.x, o.y), ref)));
#else
    // one 2x2 comparison, bilinearly weighted, from plain texel fetches: llvmpipe's
    // depth-compare sampler costs more than these four fetches
    vec2 size = 1.0 / u_shadow_texel;
    vec2 t = p.xy * size - 0.5;
    ivec2 i0 = ivec2(floor(t));
    vec2 f = t - vec2(i0);
    ivec2 hi = ivec2(size) - 1;
    float a = step(ref, texelFetch(u_shadow_map, clamp(i0, ivec2(0), hi), 0).r);
    float b = step(ref, texelFetch(u_shadow_map, clamp(i0 + ivec2(1, 0), ivec2(0), hi), 0).r);
    float c = step(ref, texelFetch(u_shadow_map, clamp(i0 + ivec2(0, 1), ivec2(0), hi), 0).r);
    float d = step(ref, texelFetch(u_shadow_map, clamp(i0 + ivec2(1, 1), ivec2(0), hi), 0).r);
    return mix(mix(a, b, f.x), mix(c, d, f.x), f.y);
#endif
#else
    return 1.0;
#endif
}

vec3 ambient_light(vec3 N) {
#if SH_AMBIENT
    // Ramamoorthi & Hanrahan 2001: irradiance from 9 coefficients, basis constants folded in
    return max(u_sh[0]
        + u_sh[1] * N.y + u_sh[2] * N.z + u_sh[3] * N.x
        + u_sh[4] * (N.x * N.y) + u_sh[5] * (N.y * N.z) + u_sh[6] * (3.0 * N.z * N.z - 1.0)
        + u_sh[7] * (N.x * N.z) + u_sh[8] * (N.x * N.x - N.y * N.y), vec3(0.0));
#else
    return u_ambient;
#endif
}

vec3 tone_map(vec3 c) {
#if TONEMAP
    c *= u_exposure;
    return clamp((c * (2.51 * c + 0.03)) / (c * (2.43 * c + 0.59) + 0.14), 0.0, 1.0);  // ACES (Narkowicz)
#else
    return c * u_exposure;
#endif
}

#if DETAIL
// the tiling detail map projected along the normal's dominant mesh axis (one fetch: a software
// rasteriser pays per texture fetch; the axis switches fall where the surface is at 45 degrees
// to two axes, and fine pores hide the seam): perturbed normal (world), roughness multiplier
vec3 detail_normal(vec3 N, out float rough_mul) {
    vec3 n_obj = transpose(u_model_rot) * N;
    vec3 w = abs(n_obj);
    vec3 q = v_object * u_detail_scale;
    vec2 uv;
    vec3 tu, tv;                          // mesh axes the map's x and y run along
    if (w.z >= w.x && w.z >= w.y) { uv = q.xy; tu = vec3(1.0, 0.0, 0.0); tv = vec3(0.0, 1.0, 0.0); }
    else if (w.x >= w.y)          { uv = q.zy; tu = vec3(0.0, 0.0, 1.0); tv = vec3(0.0, 1.0, 0.0); }
    else                          { uv = q.xz; tu = vec3(1.0, 0.0, 0.0); tv = vec3(0.0, 0.0, 1.0); }
    vec4 t = texture(u_detail, uv);
    vec2 d = t.rg * 2.0 - 1.0;
    rough_mul = 2.0 * t.b;
    return normalize(N + u_detail_strength * (u_model_rot * (d.x * tu + d.y * tv)));
}
#endif

#if USE_NORMAL_MAP
vec3 perturb_normal(vec3 N, vec3 p, vec2 uv) {
    vec3 dp1 = dFdx(p), dp2 = dFdy(p);
    vec2 duv1 = dFdx(uv), duv2 = dFdy(uv);
    vec3 dp2perp = cross(dp2, N), dp1perp = cross(N, dp1);
    vec3 T = dp2perp * duv1.x + dp1perp * duv2.x;
    vec3 B = dp2perp * duv1.y + dp1perp * duv2.y;
    float invmax = inversesqrt(max(max(dot(T, T), dot(B, B)), 1e-20));
    vec3 t = texture(u_normal_map, v_uv).xyz * 2.0 - 1.0;
    return normalize(mat3(T * invmax, B * invmax, N) * t);
}
#endif

void main() {
    vec3 N = normalize(v_normal);
    if (!gl_FrontFacing) N = -N;          // open meshes (neck, mouth) show their inside
#if USE_NORMAL_MAP
    N = perturb_normal(N, v_world, v_uv);
#endif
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
#if MATERIALS && MATERIAL_KIND == 1
    // ---- eye: sclera, iris, pupil from the direction out of the eyeball centre; own shading
    vec3 c = v_object.x > 0.0 ? u_eye_center[0] : u_eye_center[1];
    vec3 d = normalize(v_object - c);
    float r = length(d.xy) * step(0.0, d.z) + step(d.z, 0.0);   // sin of the angle off the gaze (+z)
    float ang = atan(d.y, d.x);
    float fibres = 0.75 + 0.25 * sin(ang * 37.0 + 9.0 * r) * sin(ang * 23.0 - 5.0 * r);
    float limbus = smoothstep(u_iris_size * 0.78, u_iris_size, r);
    vec3 iris = u_iris_color * fibres * mix(1.0, 0.35, limbus) * mix(1.25, 0.8, r / u_iris_size);
    float in_iris = 1.0 - smoothstep(u_iris_size * 0.97, u_iris_size * 1.03, r);
    float in_pupil = 1.0 - smoothstep(u_pupil_size * 0.9, u_pupil_size * 1.1, r);
    vec3 sclera = albedo * mix(1.0, 0.82, smoothstep(0.55, 0.95, r));   // greyer towards the corners
    vec3 eye_albedo = mix(mix(sclera, iris, in_iris), vec3(0.008), in_pupil);
    vec3 En = normalize(u_model_rot * d);                                // the eyeball's smooth normal
    float s = shadow_factor(En, L);
    float wrap = max((dot(En, L) + 0.25) / 1.25, 0.0);
    float ao = v_material.w;
    color = eye_albedo * (wrap * s * u_light_color + ao * ambient_light(En));
    // cornea: a sharp, strong highlight over the iris and a weak one over the wet sclera
    vec3 H = normalize(L + V);
    float glint = pow(max(dot(En, H), 0.0), 600.0) * mix(0.6, 6.0, in_iris);
    float Fv = fresnel_schlick(En, V, 0.025);
    color += (glint * s * u_light_color) + Fv * 0.3 * ao * ambient_light(reflect(-V, En));
#elif MATERIALS && MATERIAL_KIND >= 2
    // ---- teeth, tongue, lashes: wrapped diffuse, a dull specular
    float s = shadow_factor(N, L);
    float wrap = max((ndotl + 0.3) / 1.3, 0.0);
    vec3 H = normalize(L + V);
    float spec = pow(max(dot(N, H), 0.0), mix(80.0, 8.0, v_material.y)) * 0.25 * v_material.z;
    color = albedo * (wrap * s * u_light_color + v_material.w * ambient_light(N)) + spec * s * u_light_color;
#elif SKIN_MODE
#if PIXEL_CURVATURE
    // Penner's per-pixel estimate |dN| / |dP| from screen-space derivatives
    float curvature = length(fwidth(v_normal)) / max(length(fwidth(v_world)), 1e-8);
#else
    float curvature = v_curvature;
#endif
#if MATERIALS
    float translucency = v_material.x;
    float roughness = clamp(u_roughness * v_material.y, u_m_min, 1.0);
#if USE_ROUGHNESS_MAP
    roughness = clamp(texture(u_roughness_map, v_uv).r * v_material.y, u_m_min, 1.0);
#endif
    float spec_scale = v_material.z;
    curvature *= 1.0 + 0.5 * translucency;          // thin, translucent parts scatter further
#else
    float translucency = 0.0;
    float roughness = u_roughness;
    float spec_scale = 1.0;
#endif
    vec3 Ns = N;                                    // specular normal
#if DETAIL
    float rough_mul;
    Ns = detail_normal(N, rough_mul);
    roughness = clamp(roughness * rough_mul, u_m_min, 1.0);
    // scattering blurs the fine relief for the diffuse: a little of it only
    vec3 Nd = normalize(mix(N, Ns, 0.3));
    ndotl = dot(Nd, L);
#endif
    float s = shadow_factor(N, L);
    // penumbrae of skin are red: light scattered under the skin into the shadow's edge
    vec3 shadow_rgb = vec3(pow(s, 0.7), pow(s, 1.1), pow(s, 1.3));
    vec2 t = vec2(ndotl * 0.5 + 0.5, curvature * u_curvature_scale);
    vec3 diffuse = texture(u_diffuse_lut, lut_coord(t, u_diffuse_lut_size)).rgb;
    // light through thin parts (ears, nostrils) from behind
    vec3 transmit = translucency * vec3(1.0, 0.22, 0.10) * pow(max(-ndotl, 0.0), 1.5) * max(dot(-L, V), 0.2) * 0.3;
    float m_v = (roughness - u_m_min) / (1.0 - u_m_min);
    vec3 H = L + V;
    float spec = 0.0;
    float ndl_s = dot(Ns, L);
    if (ndl_s > 0.0) {
        vec3 Hn = normalize(H);
        float p1 = 2.0 * texture(u_beckmann_lut, lut_coord(vec2(max(dot(Ns, Hn), 0.0), m_v), u_beckmann_lut_size)).r;
        float p2 = p1 * p1;
        float p4 = p2 * p2;
        spec = ndl_s * u_specular * spec_scale * max(p4 * p4 * p2 * fresnel_schlick(Hn, V, 0.028) / dot(H, H), 0.0);
    }
#if MATERIALS
    float ao = v_material.w;
#else
    float ao = 1.0;
#endif
    color = albedo * (diffuse * shadow_rgb * u_light_color + transmit * u_light_color + ao * ambient_light(N))
            + spec * s * u_light_color;
#else
    float lambert = max(ndotl, 0.0);
    vec3 R = reflect(-L, N);
    float phong = ndotl > 0.0 ? pow(max(dot(R, V), 0.0), u_phong_shininess) : 0.0;
    float s = shadow_factor(N, L);
#if MATERIALS
    float ao = v_material.w;
#else
    float ao = 1.0;
#endif
    color = albedo * (lambert * s * u_light_color + ao * ambient_light(N)) + u_phong_specular * phong * s * u_light_color;
#endif
    float alpha = 1.0;
#if MATERIALS && MATERIAL_KIND == 3
    // lashes: two staggered rows of ~62 strands each across the lid (u runs along it; an adult
    // upper lid carries 90-160 lashes in two or three rows), anti-aliased by their screen width;
    // where they get thinner than a pixel they blend to their mean coverage, so a lid seen from
    // afar keeps the dark line its lash roots make (one row of ~45 thinner strands had left a
    // closed lid's closure line fainter than the crease above it). The roots lie on the lid
    // margin next to the eyeball's surface (the strips turn about the eyeball's centre with the
    // lids, animator.rig.lashes); each strip's visible strand length, in eye radii, comes in the
    // translucency slot (animator.render.materials.lash_lengths), and the strands thin and fade
    // towards their tips.
    vec3 ec = v_object.x > 0.0 ? u_eye_center[0] : u_eye_center[1];
    float out_of_eye = length(v_object - ec) - u_eye_radius;
    float cov_all = 0.0;
    for (int row = 0; row < 2; row++) {
        float f = v_uv.x * 1300.0 + 0.5 * float(row);
        // each strand its own length and a small sideways offset (a hash of its index and row),
        // so the fringe is uneven as lashes are, not a comb
        float strand = floor(f) + 977.0 * float(row);
        float h1 = fract(sin(strand * 12.9898) * 43758.5453);
        float h2 = fract(sin(strand * 78.233) * 12543.853);
        float len = max(v_material.x, 0.05) * (0.6 + 0.4 * h1);
        float t = 1.0 - smoothstep(0.02 * u_eye_radius, len * u_eye_radius, out_of_eye);
        float fw = max(fwidth(f), 1e-4);
        float half_width = 0.08 + 0.22 * t;
        float cov = clamp((half_width - abs(fract(f) - 0.5 - 0.25 * (h2 - 0.5))) / fw + 0.5, 0.0, 1.0);
        cov = t * mix(cov, 2.0 * half_width, smoothstep(0.4, 1.2, fw));
        cov_all = 1.0 - (1.0 - cov_all) * (1.0 - cov);
    }
    alpha = 0.9 * cov_all;
#endif
    vec3 shown = srgb_encode(tone_map(color));
#if NECK_FADE
    // the bust's cut neck fades into the background (mixed after encoding, so a render over
    // black and one over white give the fade back as coverage)
    shown = mix(u_background, shown, smoothstep(u_fade_y.x, u_fade_y.y, v_object.y));
#endif
    frag_color = vec4(shown, alpha);
}
