// A random but fixed orientation per flake: a unit quaternion from a hash of its orientation seed
// (a float in [0, 1) per instance, itself hashed from the particle id, so it survives rows moving).
// (Uniform on the rotation group: Shoemake's method with three uniform numbers u1, u2, u3.)
float hash1(uint x) {
    x ^= x >> 16; x *= 0x7feb352du; x ^= x >> 15; x *= 0x846ca68bu; x ^= x >> 16;
    return float(x) / 4294967295.0;
}

mat3 instance_rotation(float seed) {
    uint k = floatBitsToUint(seed) * 3u;
    float u1 = hash1(k), u2 = hash1(k + 1u) * 6.2831853, u3 = hash1(k + 2u) * 6.2831853;
    float a = sqrt(1.0 - u1), b = sqrt(u1);
    vec4 q = vec4(a * sin(u2), a * cos(u2), b * sin(u3), b * cos(u3));  // x, y, z, w
    float x = q.x, y = q.y, z = q.z, w = q.w;
    return mat3(
        1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z), 2.0 * (x * z - w * y),
        2.0 * (x * y - w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z + w * x),
        2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y));
}
