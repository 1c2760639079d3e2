#version 330 core
layout(location = 0) in vec3 a_position;   // m, world
layout(location = 1) in vec3 a_normal;     // unit, world
layout(location = 2) in float a_occlusion; // fraction of the sky the vertex sees, [0, 1]
uniform mat4 u_view_proj;
out vec3 v_world;
out vec3 v_normal;
out float v_occlusion;
void main() {
    v_world = a_position;
    v_normal = a_normal;
    v_occlusion = a_occlusion;
    gl_Position = u_view_proj * vec4(a_position, 1.0);
}
