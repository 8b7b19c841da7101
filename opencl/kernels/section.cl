/* section.cl: the backward walk of exact cross sections (appended to marble.cl).
 *
 * The host prepends the record layout (#define REC_SIZE, R_*, T_*; opencl/records.py) and
 * marble.cl, whose tool functions and math this file reuses, with the same variant options
 * (LANES, GROUPS, USE_BUILTIN_MATH).
 *
 * The records are those of the forward kernel (pack_tools) with the strength of every
 * non-sphere tool negated by the host (COEF, AMP0/1): line, comb and wave
 * then compute Q - d(Q), shell and vortex rotate by -theta, weld by -twist, which are the
 * closed-form inverses of tools.md. Sphere records are unchanged and undone by t_sphere_inv.
 *
 * Positions are SoA float32 (x, y, z planes of `stride` floats) relative to a host origin.
 * Walking k from n_tools down, the position after undoing records [stops[j], n_tools) is
 * written to out + 3 * j * stride (stops are non-increasing). Disabled records are skipped.
 */

/* inverse sphere insertion: C + (Q - C) cbrt(|Q - C|^3 - r^3) / |Q - C|; points inside the
 * ball (no preimage) go to C. d^3 - r^3 is factored as (d - r)(d^2 + d r + r^2), which keeps
 * the float32 cancellation next to the surface to the rounding of d itself. */
INL void t_sphere_inv(rec_t r, real_t *px, real_t *py, real_t *pz) {
    const float ax = r[R_AX], ay = r[R_AY], az = r[R_AZ], rad = r[R_RADIUS];
    real_t qx = *px - ax, qy = *py - ay, qz = *pz - az;
    real_t d2 = qx * qx + qy * qy + qz * qz;
    real_t d = m_sqrt(d2);
    real_t s = (d - rad) * (d2 + d * rad + rad * rad);
    int_t outside = s > 0.0f;
    real_t rest = m_cbrt(SEL(SPLAT(1.0f), s, outside));
    real_t scale = SEL(SPLAT(0.0f), rest / SEL(SPLAT(1.0f), d, outside), outside);
    *px = ax + qx * scale;
    *py = ay + qy * scale;
    *pz = az + qz * scale;
}

#define EACH_GROUP(call) \
    for (int g = 0; g < GROUPS; ++g) { call; }

__kernel void section_walk(__global const float *pos_in, __global float *out,
                           __global const float *records, __global const int *stops,
                           const int n_tools, const int n_stops, const int n, const int stride) {
    const int base = (int)get_global_id(0) * SPAN;
    if (base >= n) return;
    real_t x[GROUPS], y[GROUPS], z[GROUPS];
    const int_t all = (int_t)(-1);
    for (int g = 0; g < GROUPS; ++g) {
        const int i = base + g * LANES;
        x[g] = LOADF(pos_in, i);
        y[g] = LOADF(pos_in + stride, i);
        z[g] = LOADF(pos_in + 2 * stride, i);
    }
    int k = n_tools;
    for (int j = 0; j < n_stops; ++j) {
        const int stop = stops[j];
        for (; k > stop; --k) {
            rec_t r = records + (k - 1) * REC_SIZE;
            if (r[R_ENABLED] == 0.0f) continue;
            switch ((int)r[R_TYPE]) {
            case T_SPHERE: EACH_GROUP(t_sphere_inv(r, &x[g], &y[g], &z[g])) break;
            case T_LINE: EACH_GROUP(t_line(r, 0, &x[g], &y[g], &z[g], all)) break;
            case T_COMB: EACH_GROUP(t_line(r, 1, &x[g], &y[g], &z[g], all)) break;
            case T_SHELL: EACH_GROUP(t_shell(r, 0, &x[g], &y[g], &z[g], all)) break;
            case T_VORTEX: EACH_GROUP(t_shell(r, 1, &x[g], &y[g], &z[g], all)) break;
            case T_WAVE: EACH_GROUP(t_wave(r, &x[g], &y[g], &z[g], all)) break;
            case T_WELD: EACH_GROUP(t_weld(r, &x[g], &y[g], &z[g], all)) break;
            default: break;
            }
        }
        __global float *o = out + 3 * j * stride;
        for (int g = 0; g < GROUPS; ++g) {
            const int i = base + g * LANES;
            STOREF(x[g], o, i);
            STOREF(y[g], o + stride, i);
            STOREF(z[g], o + 2 * stride, i);
        }
    }
}
