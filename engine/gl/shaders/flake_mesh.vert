#version 330 core
// Flakes as a small mesh (e.g. resources/flake.obj, unit radius), instanced: scaled by the radius,
// turned by a fixed random rotation per instance, moved to the flake's centre.
#include "rotation.glsl"
layout(location = 0) in vec3 a_position;   // mesh vertex, unit radius
layout(location = 1) in vec3 a_normal;
layout(location = 2) in vec4 a_instance;   // xyz centre (m), w radius (m)
layout(location = 3) in float a_seed;      // orientation seed in [0, 1) (from the particle id)
uniform mat4 u_view_proj;
uniform float u_radius_scale;
out vec3 v_world;
out vec3 v_normal;
void main() {
    mat3 R = instance_rotation(a_seed);
    v_world = a_instance.xyz + R * a_position * a_instance.w * u_radius_scale;
    v_normal = R * a_normal;
    gl_Position = u_view_proj * vec4(v_world, 1.0);
}
