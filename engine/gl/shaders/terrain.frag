#version 330 core
// Snow on the gentle parts, rock showing through where the slope is steep; lit by sun and sky, shadowed.
#include "common.glsl"
in vec3 v_world;
in vec3 v_normal;
in float v_occlusion;
uniform vec3 u_snow;
uniform vec3 u_rock;
out vec4 frag;

float hash(vec2 p) { return fract(sin(dot(p, vec2(127.1, 311.7))) * 43758.5453); }

// Value noise: bilinear blend of hashed lattice values, smoothstepped; two octaves make wind-packed patches.
float noise(vec2 p) {
    vec2 i = floor(p), f = fract(p);
    vec2 u = f * f * (3.0 - 2.0 * f);
    return mix(mix(hash(i), hash(i + vec2(1, 0)), u.x), mix(hash(i + vec2(0, 1)), hash(i + vec2(1, 1)), u.x), u.y);
}

void main() {
    vec3 n = normalize(v_normal);
    if (!gl_FrontFacing) n = -n;
    // Slope: n.y = cos(angle to vertical). Rock from about 50 degrees on, blended over 10 degrees.
    float rock = smoothstep(0.70, 0.55, n.y);
    float patches = 0.6 * noise(v_world.xz / 23.0) + 0.4 * noise(v_world.xz / 4.1);
    vec3 albedo = mix(u_snow * (0.92 + 0.09 * patches), u_rock, rock);
    float shadow = shadow_factor(v_world, n);
    float ndl = max(dot(n, u_light_dir), 0.0);
    // Sky light reaches a gully less than a ridge (v_occlusion); the sun is blocked only by the shadow map.
    vec3 light = u_ambient * (0.55 + 0.45 * n.y) * v_occlusion + u_light_color * ndl * shadow;
    frag = encode(apply_fog(albedo * light, v_world));
}
