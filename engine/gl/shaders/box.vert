#version 330 core
// Overlay wire boxes, instanced: unit cube edges scaled per instance.
layout(location = 0) in vec3 a_unit;       // cube corner in [-1, 1]^3
layout(location = 1) in vec4 a_instance;   // xyz centre (m), w half edge (m)
layout(location = 2) in vec3 a_scale;      // per-axis factor on the half edge (default 1, 1, 1)
uniform mat4 u_view_proj;
void main() {
    gl_Position = u_view_proj * vec4(a_instance.xyz + a_unit * a_instance.w * a_scale, 1.0);
}
