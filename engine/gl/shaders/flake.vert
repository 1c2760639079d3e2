#version 330 core
// Sphere impostor: a camera-facing quad per flake (instanced), the sphere is ray-traced per fragment.
layout(location = 0) in vec2 a_corner;     // quad corner in [-1, 1]^2
layout(location = 1) in vec4 a_instance;   // xyz centre (m, world), w radius (m)
uniform mat4 u_view;
uniform mat4 u_proj;
uniform float u_radius_scale;
out vec3 v_view_pos;       // the quad point, view space
flat out vec3 v_center;    // sphere centre, view space
flat out float v_radius;
void main() {
    float r = a_instance.w * u_radius_scale;
    vec3 c = (u_view * vec4(a_instance.xyz, 1.0)).xyz;
    // Off the view axis a sphere's outline is an ellipse up to 1/cos(half fov) wider than r: grow the quad 30 %.
    vec3 p = c + vec3(a_corner * r * 1.3, 0.0);
    v_view_pos = p;
    v_center = c;
    v_radius = r;
    gl_Position = u_proj * vec4(p, 1.0);
}
