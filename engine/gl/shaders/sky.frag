#version 330 core
// Sky gradient by the view ray's elevation, with a glow around the sun.
in vec2 v_ndc;
uniform mat4 u_inv_view_proj;
uniform vec3 u_light_dir;
uniform vec3 u_zenith;
uniform vec3 u_horizon;
out vec4 frag;
void main() {
    vec4 a = u_inv_view_proj * vec4(v_ndc, -1.0, 1.0);
    vec4 b = u_inv_view_proj * vec4(v_ndc, 1.0, 1.0);
    vec3 ray = normalize(b.xyz / b.w - a.xyz / a.w);
    float h = clamp(ray.y, -0.2, 1.0);
    vec3 c = mix(u_horizon, u_zenith, pow(max(h, 0.0), 0.6));
    c = mix(c, u_horizon * 0.8, clamp(-h * 5.0, 0.0, 1.0));
    float sun = max(dot(ray, u_light_dir), 0.0);
    c += vec3(1.0, 0.9, 0.7) * (pow(sun, 600.0) * 4.0 + pow(sun, 12.0) * 0.25);
    frag = vec4(pow(clamp(c, 0.0, 1.0), vec3(1.0 / 2.2)), 1.0);
}
