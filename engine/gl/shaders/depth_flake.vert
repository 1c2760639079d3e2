#version 330 core
// Shadow pass, flakes: a quad facing the sun (orthographic light), depth of the sphere's sunlit cap.
layout(location = 0) in vec2 a_corner;
layout(location = 1) in vec4 a_instance;
uniform mat4 u_light_view;
uniform mat4 u_light_proj;
uniform float u_radius_scale;
out vec2 v_uv;
flat out vec3 v_center;
flat out float v_radius;
void main() {
    float r = a_instance.w * u_radius_scale;
    vec3 c = (u_light_view * vec4(a_instance.xyz, 1.0)).xyz;
    v_uv = a_corner;
    v_center = c;
    v_radius = r;
    gl_Position = u_light_proj * vec4(c + vec3(a_corner * r, 0.0), 1.0);
}
