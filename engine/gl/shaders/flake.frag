#version 330 core
#include "common.glsl"
in vec3 v_view_pos;
flat in vec3 v_center;
flat in float v_radius;
uniform mat4 u_proj;
uniform mat4 u_inv_view;
uniform vec3 u_albedo;
uniform vec4 u_tint;        // rgb tint mixed in by a (sleeping overlay)
out vec4 frag;
void main() {
    // Ray from the eye (view origin) through this fragment: x = t d. Hit the sphere |x - c| = r:
    // t = d.c - sqrt((d.c)^2 - (|c|^2 - r^2)), the nearer root.
    vec3 d = normalize(v_view_pos);
    float b = dot(d, v_center);
    float disc = b * b - (dot(v_center, v_center) - v_radius * v_radius);
    if (disc < 0.0) discard;
    float t = b - sqrt(disc);
    vec3 hit = t * d;
    vec4 clip = u_proj * vec4(hit, 1.0);
    gl_FragDepth = clip.z / clip.w * 0.5 + 0.5;
    vec3 n_view = (hit - v_center) / v_radius;
    vec3 n = normalize(mat3(u_inv_view) * n_view);
    vec3 world = (u_inv_view * vec4(hit, 1.0)).xyz;
    vec3 albedo = mix(u_albedo, u_tint.rgb, u_tint.a);
    // The lookup starts two radii towards the sun: snow packs are bright because light scatters
    // through them, so a flake is not darkened by its touching neighbours, only by what lies farther.
    float s = shadow_factor(world + u_light_dir * (2.0 * v_radius), n);
    // Snow is translucent: wrap lighting (light reaching a little past the terminator) and a
    // little sunlight scattered through even where the flake is shadowed.
    float wrap = max((dot(n, u_light_dir) + 0.4) / 1.4, 0.0);
    vec3 c = albedo * (u_ambient * (0.75 + 0.25 * n.y) * 1.5 + u_light_color * wrap * (0.4 + 0.6 * s));
    // A soft sheen towards the sun (snow crystals), only where the sun reaches.
    vec3 h = normalize(u_light_dir + normalize(u_eye - world));
    c += u_light_color * 0.25 * pow(max(dot(n, h), 0.0), 24.0) * s;
    frag = encode(apply_fog(c, world));
}
