#version 330 core
// Shadow pass for mesh flakes: the same placement as flake_mesh.vert, seen from the sun.
#include "rotation.glsl"
layout(location = 0) in vec3 a_position;
layout(location = 2) in vec4 a_instance;
layout(location = 3) in float a_seed;     // orientation seed in [0, 1) (from the particle id)
uniform mat4 u_light_vp;
uniform float u_radius_scale;
void main() {
    mat3 R = instance_rotation(a_seed);
    gl_Position = u_light_vp * vec4(a_instance.xyz + R * a_position * a_instance.w * u_radius_scale, 1.0);
}
