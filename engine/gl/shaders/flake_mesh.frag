#version 330 core
#include "common.glsl"
in vec3 v_world;
in vec3 v_normal;
uniform vec3 u_albedo;
uniform vec4 u_tint;
out vec4 frag;
void main() {
    vec3 n = normalize(v_normal);
    if (!gl_FrontFacing) n = -n;  // thin two-sided crystal
    float s = shadow_factor(v_world, n);
    float wrap = max((dot(n, u_light_dir) + 0.4) / 1.4, 0.0);
    vec3 albedo = mix(u_albedo, u_tint.rgb, u_tint.a);
    vec3 c = albedo * (u_ambient * 1.5 + u_light_color * wrap * (0.4 + 0.6 * s));
    frag = encode(apply_fog(c, v_world));
}
