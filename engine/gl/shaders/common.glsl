// Shared by the lit shaders: shadow lookup with PCF, sky colour, fog and output gamma.
// Colours are linear; the output is gamma-encoded once at the end (pow 1/2.2).

uniform sampler2D u_shadow_map;   // depth of the nearest caster seen from the sun, [0, 1]
uniform mat4 u_light_vp;          // world -> light clip space
uniform int u_use_shadow;         // 0 when the shadow pass did not run this frame
uniform vec2 u_shadow_texel;      // 1 / shadow map size
uniform float u_texel_world;      // m: edge of one shadow texel in the world
uniform float u_depth_bias;       // depth units added before the compare (fights acne)
uniform vec3 u_light_dir;         // towards the sun, unit
uniform vec3 u_light_color;
uniform vec3 u_ambient;
uniform vec3 u_eye;               // camera position, m
uniform vec3 u_fog_color;
uniform float u_fog_density;      // 1/m
uniform float u_exposure;         // linear scale before the tone curve

#ifndef PCF_RADIUS
#define PCF_RADIUS 2
#endif

// Fraction of sunlight reaching world point p with surface normal n, in [0, 1].
// Normal-offset shadows: the lookup point moves along the normal by about a texel,
// more where the light grazes the surface, which removes acne without a large
// depth bias (and so without peter-panning: the offset is one texel, a few cm).
float shadow_factor(vec3 p, vec3 n) {
    if (u_use_shadow == 0) return 1.0;
    float ndl = clamp(dot(n, u_light_dir), 0.0, 1.0);
    vec3 q = p + n * u_texel_world * (1.0 + 2.0 * (1.0 - ndl));
    vec4 lc = u_light_vp * vec4(q, 1.0);
    vec3 s = lc.xyz / lc.w * 0.5 + 0.5;
    if (s.x <= 0.0 || s.x >= 1.0 || s.y <= 0.0 || s.y >= 1.0 || s.z >= 1.0) return 1.0;
    float lit = 0.0;
    for (int i = -PCF_RADIUS; i <= PCF_RADIUS; ++i) {
        for (int j = -PCF_RADIUS; j <= PCF_RADIUS; ++j) {
            float d = texture(u_shadow_map, s.xy + vec2(i, j) * u_shadow_texel).r;
            lit += (s.z - u_depth_bias <= d) ? 1.0 : 0.0;
        }
    }
    float taps = float((2 * PCF_RADIUS + 1) * (2 * PCF_RADIUS + 1));
    return lit / taps;
}

// Sun and sky light on a surface: Lambert sun, hemispheric sky (brighter from above).
vec3 lighting(vec3 n, float shadow) {
    float ndl = max(dot(n, u_light_dir), 0.0);
    float sky = 0.55 + 0.45 * n.y;
    return u_ambient * sky + u_light_color * ndl * shadow;
}

vec3 apply_fog(vec3 color, vec3 p) {
    float f = 1.0 - exp(-u_fog_density * distance(p, u_eye));
    return mix(color, u_fog_color, clamp(f, 0.0, 0.85));
}

// Filmic tone curve (Narkowicz's fit of ACES): sunlit snow rolls off instead of clipping to white,
// so the relief of a snow field stays visible. Then gamma 2.2.
vec3 tonemap(vec3 x) {
    return clamp((x * (2.51 * x + 0.03)) / (x * (2.43 * x + 0.59) + 0.14), 0.0, 1.0);
}

vec4 encode(vec3 linear) {
    return vec4(pow(tonemap(linear * u_exposure), vec3(1.0 / 2.2)), 1.0);
}
