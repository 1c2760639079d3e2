#version 330 core
in vec2 v_uv;
flat in vec3 v_center;
flat in float v_radius;
uniform mat4 u_light_proj;
void main() {
    float q = dot(v_uv, v_uv);
    if (q > 1.0) discard;
    // The sphere surface facing the light is z = c.z + r sqrt(1 - |uv|^2) in light view space.
    vec3 p = v_center + vec3(v_uv * v_radius, v_radius * sqrt(1.0 - q));
    vec4 clip = u_light_proj * vec4(p, 1.0);
    gl_FragDepth = clip.z / clip.w * 0.5 + 0.5;
}
