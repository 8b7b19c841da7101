/* marble.cl: one generic kernel that applies a whole tool history to every vertex.
 *
 * The host prepends the record layout (#define REC_SIZE, R_*, T_*; see opencl/records.py)
 * and the variant options:
 *   LANES  8: SoA float8 lanes (CPU devices, PoCL does not auto-vectorise scalar code)
 *          1: one vertex per work-item (GPUs)
 *   GROUPS independent lane groups per work-item (2 on CPUs: instruction-level parallelism)
 *   USE_BUILTIN_MATH  use the OpenCL exp/sincos/cbrt builtins instead of the inlined
 *          polynomials (PoCL does not inline its builtins; GPUs have fast ones).
 *
 * Positions are SoA float32 in one buffer: x at [0, stride), y at [stride, 2 stride),
 * z at [2 stride, 3 stride), relative to a host-chosen origin. Vertex i is deformed by the
 * enabled records k in [k0, k1) with birth[i] <= k (the per-lane mask keeps the others).
 * pos_in may equal pos_out (every work-item reads its own vertices before writing them).
 */

#ifndef LANES
#define LANES 8
#endif
#ifndef GROUPS
#define GROUPS 2
#endif
#define SPAN (LANES * GROUPS)

#if LANES == 8
typedef float8 real_t;
typedef int8 int_t;
/* direct vector access: i is a multiple of 8, buffers are 32-byte aligned (vload8 is a call) */
#define LOADF(p, i) (*(__global const float8 *)((p) + (i)))
#define LOADI(p, i) (*(__global const int8 *)((p) + (i)))
#define STOREF(v, p, i) (*(__global float8 *)((p) + (i)) = (v))
#define AS_INT(x) as_int8(x)
#define AS_REAL(x) as_float8(x)
#define TO_INT(x) convert_int8(x)
#define TO_REAL(x) convert_float8(x)
#elif LANES == 1
typedef float real_t;
typedef int int_t;
#define LOADF(p, i) ((p)[i])
#define LOADI(p, i) ((p)[i])
#define STOREF(v, p, i) ((p)[i] = (v))
#define AS_INT(x) as_int(x)
#define AS_REAL(x) as_float(x)
#define TO_INT(x) convert_int(x)
#define TO_REAL(x) convert_float(x)
#else
#error "LANES must be 8 or 1"
#endif

#define SPLAT(c) ((real_t)(c))
/* PoCL does not inline its builtins (select, min, sqrt... are calls): use the ternary
 * operator (component-wise on vectors, lowered to an IR select) and force inlining. */
#define SEL(a, b, c) ((c) ? (b) : (a))
#define INL inline __attribute__((always_inline))
#define IMIN(a, b) ((a) < (b) ? (a) : (b))
typedef __global const float *rec_t;

/* ------------------------------------------------------------------------------------------
 * inlined math (float32 accuracy over the ranges the tools produce) */

/* 1.5 * 2^23: adding it rounds |x| < 2^22 to an integer held in the low mantissa bits. */
#define RINT_MAGIC 12582912.0f
#define RINT_MAGIC_BITS 0x4B400000

INL real_t m_abs(real_t x) { return AS_REAL(AS_INT(x) & 0x7fffffff); }

/* floor for |x| < 2^31 (truncate, then step down where truncation went up) */
INL real_t m_floor(real_t x) {
    real_t t = TO_REAL(TO_INT(x));
    return SEL(t, t - 1.0f, t > x);
}

/* distance from s to the nearest multiple of k (tools.md tri, floored modulo) */
INL real_t m_tri(real_t s, float k, float inv_k) {
    real_t mod = s - k * m_floor(s * inv_k);
    return 0.5f * k - m_abs(mod - 0.5f * k);
}

#ifdef USE_BUILTIN_MATH

INL real_t m_sqrt(real_t x) { return sqrt(x); }
INL real_t m_exp(real_t x) { return exp(x); }
INL void m_sincos(real_t x, real_t *s, real_t *c) { *s = sincos(x, c); }
INL real_t m_sin(real_t x) { return sin(x); }
INL real_t m_cbrt(real_t x) { return cbrt(x); }

#else

/* sqrt of x >= 0: bit-trick estimate of 1/sqrt(x) (error < 3.5%), three
 * Newton steps (quadratic: 1.7e-3, 4.5e-6, 3e-11), then sqrt = x * rsqrt (0 stays 0). */
INL real_t m_sqrt(real_t x) {
    real_t y = AS_REAL(0x5f3759df - (AS_INT(x) >> 1));
    real_t hx = 0.5f * x;
    y = y * (1.5f - hx * y * y);
    y = y * (1.5f - hx * y * y);
    y = y * (1.5f - hx * y * y);
    return x * y;
}

/* exp: x = n ln2 + r, |r| <= ln2/2, degree-6 polynomial (Cephes expf), scale by 2^n via the
 * exponent bits. Clamped to [-87.3, 88]: below that the result (< 1.2e-38) is irrelevant. */
INL real_t m_exp(real_t x) {
    x = SEL(x, SPLAT(-87.3f), x < -87.3f);
    x = SEL(x, SPLAT(88.0f), x > 88.0f);
    real_t fn = x * 1.44269504088896341f + RINT_MAGIC;
    int_t n = AS_INT(fn) - RINT_MAGIC_BITS;
    fn -= RINT_MAGIC;
    real_t r = (x - fn * 0.693359375f) - fn * -2.12194440e-4f;
    real_t z = r * r;
    real_t p = 1.9875691500e-4f;
    p = p * r + 1.3981999507e-3f;
    p = p * r + 8.3334519073e-3f;
    p = p * r + 4.1665795894e-2f;
    p = p * r + 1.6666665459e-1f;
    p = p * r + 5.0000001201e-1f;
    p = p * z + r + 1.0f;
    return p * AS_REAL((n + 127) << 23);
}

/* sin and cos: x = n pi/2 + r with a three-part pi/2 (exact n * PIO2_1 for |n| < 2^16),
 * |r| <= pi/4, Cephes sinf/cosf polynomials, quadrant from n & 3. Angles beyond 2e6 rad
 * carry no float32 information (ulp >= 0.25); they are treated as 0. */
INL void m_sincos_poly(real_t x, real_t *sp, real_t *cp, int_t *quadrant) {
    x = SEL(x, SPLAT(0.0f), m_abs(x) > 2.0e6f);
    real_t fn = x * 0.636619772367581343f + RINT_MAGIC;
    *quadrant = (AS_INT(fn) - RINT_MAGIC_BITS) & 3;
    fn -= RINT_MAGIC;
    real_t r = ((x - fn * 1.5703125f) - fn * 4.837512969970703125e-4f)
               - fn * 7.54978995489188216e-8f;
    real_t z = r * r;
    real_t s = -1.9515295891e-4f;
    s = s * z + 8.3321608736e-3f;
    s = s * z - 1.6666654611e-1f;
    *sp = (s * z) * r + r;
    real_t c = 2.443315711809948e-5f;
    c = c * z - 1.388731625493765e-3f;
    c = c * z + 4.166664568298827e-2f;
    *cp = (c * z) * z - 0.5f * z + 1.0f;
}

INL void m_sincos(real_t x, real_t *s, real_t *c) {
    real_t sp, cp;
    int_t q;
    m_sincos_poly(x, &sp, &cp, &q);
    int_t odd = (q & 1) != 0;
    real_t ss = SEL(sp, cp, odd);
    real_t cc = SEL(cp, sp, odd);
    *s = SEL(ss, -ss, (q & 2) != 0);
    *c = SEL(cc, -cc, ((q + 1) & 2) != 0);
}

INL real_t m_sin(real_t x) {
    real_t sp, cp;
    int_t q;
    m_sincos_poly(x, &sp, &cp, &q);
    real_t ss = SEL(sp, cp, (q & 1) != 0);
    return SEL(ss, -ss, (q & 2) != 0);
}

/* cbrt of s > 0: exponent-bit estimate (error < 4%), then two Halley steps (cubic). */
INL real_t m_cbrt(real_t s) {
    real_t y = AS_REAL(TO_INT(TO_REAL(AS_INT(s)) * 0.333333333f) + 709921077);
    real_t y3 = y * y * y;
    y = y * (y3 + 2.0f * s) / (2.0f * y3 + s);
    y3 = y * y * y;
    y = y * (y3 + 2.0f * s) / (2.0f * y3 + s);
    return y;
}

#endif

/* D(x) of tools.md: exponential alpha exp(x log lambda) or hyperbolic alpha lambda / (x + lambda) */
INL real_t decay(rec_t r, real_t x) {
    if (r[R_DECAY] != 0.0f) return r[R_ALPHA_LAM] / (x + r[R_LAM]);
    return r[R_ALPHA] * m_exp(x * r[R_LAM]);
}

/* ------------------------------------------------------------------------------------------
 * the tools; each computes in q = P - A and writes back only where mask is set */

INL void t_sphere(rec_t r, real_t *px, real_t *py, real_t *pz, int_t mask) {
    const float ax = r[R_AX], ay = r[R_AY], az = r[R_AZ], rad = r[R_RADIUS];
    real_t qx = *px - ax, qy = *py - ay, qz = *pz - az;
    real_t d = m_sqrt(qx * qx + qy * qy + qz * qz);
    /* a point exactly at the centre is moved by a tiny jitter first (marble_core.tools) */
    int_t at = d <= 1e-12f * rad;
    qx = SEL(qx, SPLAT(1e-9f * rad), at);
    qy = SEL(qy, SPLAT(0.0f), at);
    qz = SEL(qz, SPLAT(0.0f), at);
    d = SEL(d, SPLAT(1e-9f * rad), at);
    real_t scale = m_cbrt(d * d * d + r[R_RADIUS3]) / d;
    *px = SEL(*px, ax + qx * scale, mask);
    *py = SEL(*py, ay + qy * scale, mask);
    *pz = SEL(*pz, az + qz * scale, mask);
}

/* line (comb = 0) and comb (comb = 1, concentric or rake) */
INL void t_line(rec_t r, int comb, real_t *px, real_t *py, real_t *pz, int_t mask) {
    const float mx = r[R_MX], my = r[R_MY], mz = r[R_MZ];
    real_t qx = *px - r[R_AX], qy = *py - r[R_AY], qz = *pz - r[R_AZ];
    real_t d;
    if (comb && r[R_VARIANT] != 0.0f) {
        real_t s1 = qx * r[R_UX] + qy * r[R_UY] + qz * r[R_UZ];
        real_t s2 = qx * r[R_VX] + qy * r[R_VY] + qz * r[R_VZ];
        real_t t1 = m_tri(s1, r[R_SPACING], r[R_INV_SPACING]);
        d = m_sqrt(t1 * t1 + s2 * s2);
    } else {
        real_t t = qx * mx + qy * my + qz * mz;
        real_t ex = qx - t * mx, ey = qy - t * my, ez = qz - t * mz;
        d = m_sqrt(ex * ex + ey * ey + ez * ez);
        if (comb) d = m_tri(d, r[R_SPACING], r[R_INV_SPACING]);
    }
    real_t amount = decay(r, d);
    *px = SEL(*px, *px + amount * mx, mask);
    *py = SEL(*py, *py + amount * my, mask);
    *pz = SEL(*pz, *pz + amount * mz, mask);
}

/* P + R_m(theta) q - q, written as P + sin(theta) (m x q) - (1 - cos(theta)) perp(q) */
INL void rotate_about(float mx, float my, float mz, real_t qx, real_t qy, real_t qz,
                         real_t t, real_t theta, real_t *px, real_t *py, real_t *pz,
                         int_t mask) {
    real_t s, c;
    m_sincos(theta, &s, &c);
    real_t omc = 1.0f - c;
    real_t ex = qx - t * mx, ey = qy - t * my, ez = qz - t * mz;
    real_t cx = my * qz - mz * qy, cy = mz * qx - mx * qz, cz = mx * qy - my * qx;
    *px = SEL(*px, *px + (s * cx - omc * ex), mask);
    *py = SEL(*py, *py + (s * cy - omc * ey), mask);
    *pz = SEL(*pz, *pz + (s * cz - omc * ez), mask);
}

/* shell (signed_ = 0) and vortex (signed_ = 1), spherical or cylindrical */
INL void t_shell(rec_t r, int signed_, real_t *px, real_t *py, real_t *pz, int_t mask) {
    const float mx = r[R_MX], my = r[R_MY], mz = r[R_MZ];
    real_t qx = *px - r[R_AX], qy = *py - r[R_AY], qz = *pz - r[R_AZ];
    real_t t = qx * mx + qy * my + qz * mz;
    real_t d2;
    if (r[R_VARIANT] != 0.0f) {
        real_t ex = qx - t * mx, ey = qy - t * my, ez = qz - t * mz;
        d2 = ex * ex + ey * ey + ez * ez;
    } else {
        d2 = qx * qx + qy * qy + qz * qz;
    }
    real_t d = m_sqrt(d2);
    real_t x = d - r[R_RADIUS];
    if (!signed_) x = m_abs(x);
    int_t zero = d == 0.0f;
    real_t theta = decay(r, x) / SEL(d, SPLAT(1.0f), zero);
    theta = SEL(theta, SPLAT(0.0f), zero);
    rotate_about(mx, my, mz, qx, qy, qz, t, theta, px, py, pz, mask);
}

INL void t_wave(rec_t r, real_t *px, real_t *py, real_t *pz, int_t mask) {
    real_t qx = *px - r[R_AX], qy = *py - r[R_AY], qz = *pz - r[R_AZ];
    real_t x = qx * r[R_UX] + qy * r[R_UY] + qz * r[R_UZ];
    real_t y = qx * r[R_VX] + qy * r[R_VY] + qz * r[R_VZ];
    real_t g;
    if (r[R_VARIANT] != 0.0f) {
        g = r[R_AMP0] * m_sin(r[R_FREQ0] * m_sqrt(x * x + y * y) + r[R_PHASE0]);
    } else {
        g = r[R_AMP0] * m_sin(r[R_FREQ0] * x + r[R_PHASE0])
            + r[R_AMP1] * m_sin(r[R_FREQ1] * y + r[R_PHASE1]);
    }
    *px = SEL(*px, *px + g * r[R_MX], mask);
    *py = SEL(*py, *py + g * r[R_MY], mask);
    *pz = SEL(*pz, *pz + g * r[R_MZ], mask);
}

INL void t_weld(rec_t r, real_t *px, real_t *py, real_t *pz, int_t mask) {
    const float mx = r[R_MX], my = r[R_MY], mz = r[R_MZ];
    real_t qx = *px - r[R_AX], qy = *py - r[R_AY], qz = *pz - r[R_AZ];
    real_t t = qx * mx + qy * my + qz * mz;
    rotate_about(mx, my, mz, qx, qy, qz, t, r[R_TWIST] * m_abs(t), px, py, pz, mask);
}

/* ------------------------------------------------------------------------------------------ */

#define EACH_GROUP(call) \
    for (int g = 0; g < GROUPS; ++g) { call; }

__kernel void deform_history(__global const float *pos_in, __global float *pos_out,
                             __global const int *birth, __global const float *records,
                             const int k0, const int k1, const int n, const int stride) {
    const int base = (int)get_global_id(0) * SPAN;
    if (base >= n) return;
    real_t x[GROUPS], y[GROUPS], z[GROUPS];
    int_t b[GROUPS];
    int bmin = 0x7fffffff;
    for (int g = 0; g < GROUPS; ++g) {
        const int i = base + g * LANES;
        x[g] = LOADF(pos_in, i);
        y[g] = LOADF(pos_in + stride, i);
        z[g] = LOADF(pos_in + 2 * stride, i);
        b[g] = LOADI(birth, i);
#if LANES == 8
        int4 m4 = SEL(b[g].lo, b[g].hi, b[g].hi < b[g].lo);
        int2 m2 = SEL(m4.lo, m4.hi, m4.hi < m4.lo);
        bmin = IMIN(bmin, IMIN(m2.x, m2.y));
#else
        bmin = IMIN(bmin, b[g]);
#endif
    }
    for (int k = k0 > bmin ? k0 : bmin; k < k1; ++k) {
        rec_t r = records + k * REC_SIZE;
        if (r[R_ENABLED] == 0.0f) continue;
        const int type = (int)r[R_TYPE];
        int_t mask[GROUPS];
        for (int g = 0; g < GROUPS; ++g) mask[g] = b[g] <= k;
        switch (type) {
        case T_SPHERE: EACH_GROUP(t_sphere(r, &x[g], &y[g], &z[g], mask[g])) break;
        case T_LINE: EACH_GROUP(t_line(r, 0, &x[g], &y[g], &z[g], mask[g])) break;
        case T_COMB: EACH_GROUP(t_line(r, 1, &x[g], &y[g], &z[g], mask[g])) break;
        case T_SHELL: EACH_GROUP(t_shell(r, 0, &x[g], &y[g], &z[g], mask[g])) break;
        case T_VORTEX: EACH_GROUP(t_shell(r, 1, &x[g], &y[g], &z[g], mask[g])) break;
        case T_WAVE: EACH_GROUP(t_wave(r, &x[g], &y[g], &z[g], mask[g])) break;
        case T_WELD: EACH_GROUP(t_weld(r, &x[g], &y[g], &z[g], mask[g])) break;
        default: break;
        }
    }
    for (int g = 0; g < GROUPS; ++g) {
        const int i = base + g * LANES;
        STOREF(x[g], pos_out, i);
        STOREF(y[g], pos_out + stride, i);
        STOREF(z[g], pos_out + 2 * stride, i);
    }
}
