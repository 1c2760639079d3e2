#version 330 core
// Shadow pass, terrain: positions only.
layout(location = 0) in vec3 a_position;
uniform mat4 u_light_vp;
void main() { gl_Position = u_light_vp * vec4(a_position, 1.0); }
