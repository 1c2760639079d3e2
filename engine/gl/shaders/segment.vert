#version 330 core
// Overlay segments, instanced: vertex t = 0 at a, t = 1 at b (points: a only).
layout(location = 0) in float a_t;
layout(location = 1) in vec3 a_from;       // m
layout(location = 2) in vec3 a_to;         // m
uniform mat4 u_view_proj;
uniform float u_point_size;
void main() {
    gl_Position = u_view_proj * vec4(mix(a_from, a_to, a_t), 1.0);
    gl_PointSize = u_point_size;
}
