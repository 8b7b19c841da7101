/* marble.cl: one generic kernel that applies a whole tool history to every vertex.
 *
 * The host prepends the record layout (#define REC_SIZE, R_*, T_*; see opencl/records.py)
 * and the variant options:
 *   LANES  8: SoA float8 lanes (CPU devices, PoCL does not auto-vectorise scalar code)
 *          1: one vertex per work-item (GPUs)
 *   GROUPS lane groups per work-item (4 on CPUs: the per-record work of a work-item, the
 *          record loads and the type switch, is shared by more vertices)
 *   USE_BUILTIN_MATH  use the OpenCL exp/sincos/cbrt builtins instead of the inlined
 *          polynomials (PoCL does not inline its builtins; GPUs have fast ones).
 * On x86 CPUs with AVX (PoCL compiles for the host CPU, so __AVX__/__FMA__ are defined) the
 * vector variant uses the hardware sqrt/rsqrt/rcp/min/max/round instructions through clang's
 * target builtins (PoCL's own sqrt, fmin... are out-of-line calls).
 *
 * Positions are SoA float32 in one buffer: x at [0, stride), y at [stride, 2 stride),
 * z at [2 stride, 3 stride), relative to a host-chosen origin. Vertex i is deformed by the
 * enabled records k in [k0, k1) with birth[i] <= k (the per-lane mask keeps the others);
 * birth may be NULL: every vertex is born at 0. pos_in may equal pos_out (every work-item
 * reads its own vertices before writing them).
 *
 * Each tool works on host-folded frames (records.py: projections p . F + F_O with the tool
 * point, comb spacing, frequencies and phases folded in; rotations by the half angle in
 * turns, so sin/cos need no range reduction sign and no clamp on AVX).
 * Every tool function reads only the records of opencl/records.py (section.cl reuses them on
 * records with negated strengths) and takes a lane mask (all ones: every lane moves).
 *
 * Never build this file with -cl-fast-relaxed-math / -cl-unsafe-math-optimizations: the
 * rounding tricks ((x + MAGIC) - MAGIC) must not be re-associated away.
 */

#ifndef LANES
#define LANES 8
#endif
#ifndef GROUPS
#define GROUPS 4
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

#if LANES == 8 && defined(__AVX__) && !defined(USE_BUILTIN_MATH)
#define X86_AVX 1
#endif

#define SPLAT(c) ((real_t)(c))
/* PoCL does not inline its builtins (select, min, sqrt... are calls): use the ternary
 * operator (component-wise on vectors, lowered to an IR select) and force inlining. */
#define SEL(a, b, c) ((c) ? (b) : (a))
#define INL inline __attribute__((always_inline))
#define IMIN(a, b) ((a) < (b) ? (a) : (b))
#define IMAX(a, b) ((a) > (b) ? (a) : (b))
typedef __global const float *rec_t;

/* ------------------------------------------------------------------------------------------
 * inlined math (float32 accuracy over the ranges the tools produce) */

/* 1.5 * 2^23: adding it rounds |x| < 2^22 to an integer held in the low mantissa bits. */
#define RINT_MAGIC 12582912.0f
#define RINT_MAGIC_BITS 0x4B400000
/* RINT_MAGIC + 127: the low mantissa bits then hold n + 127, the float exponent of 2^n */
#define EXP2_MAGIC 12583039.0f

INL real_t m_abs(real_t x) { return AS_REAL(AS_INT(x) & 0x7fffffff); }

#ifdef X86_AVX
INL real_t m_min(real_t a, real_t b) { return __builtin_ia32_minps256(a, b); }
INL real_t m_max(real_t a, real_t b) { return __builtin_ia32_maxps256(a, b); }
/* round to nearest even / floor (imm 8 = nearest, 9 = toward -inf; no exceptions) */
INL real_t m_rint(real_t x) { return __builtin_ia32_roundps256(x, 8); }
INL real_t m_floor(real_t x) { return __builtin_ia32_roundps256(x, 9); }
#else
INL real_t m_min(real_t a, real_t b) { return SEL(b, a, a < b); }
INL real_t m_max(real_t a, real_t b) { return SEL(b, a, a > b); }
/* |x| < 2^22 */
INL real_t m_rint(real_t x) { return (x + RINT_MAGIC) - RINT_MAGIC; }
/* floor for |x| < 2^31 (truncate, then step down where truncation went up) */
INL real_t m_floor(real_t x) {
    real_t t = TO_REAL(TO_INT(x));
    return SEL(t, t - 1.0f, t > x);
}
#endif

#if defined(X86_AVX) && defined(__FMA__)
#define HAVE_FMA 1
/* a * b + c with one rounding (PoCL's fma() is an out-of-line call) */
INL real_t m_fma(real_t a, real_t b, real_t c) { return __builtin_ia32_vfmaddps256(a, b, c); }
#endif

#ifdef USE_BUILTIN_MATH

INL real_t m_sqrt(real_t x) { return sqrt(x); }
INL real_t m_rsqrt(real_t x) { return rsqrt(x); }
INL real_t m_rcp(real_t x) { return 1.0f / x; }
INL real_t m_cbrt(real_t x) { return cbrt(x); }
INL real_t m_exp2_neg(real_t x) { return exp2(x); }
INL real_t m_sinpi(real_t y) { return sinpi(y); }
INL void m_sincospi_r2(real_t y, real_t *s, real_t *c) {
    *s = M_SQRT2_F * sinpi(y);
    *c = M_SQRT2_F * cospi(y);
}

#else

#ifdef X86_AVX
/* vsqrtps: exact, and faster here than rsqrt + Newton (its unit runs beside the FMAs) */
INL real_t m_sqrt(real_t x) { return __builtin_ia32_sqrtps256(x); }
/* 1/sqrt(x), x > 0: 12-bit hardware estimate, one Newton step (relative error < 3e-7) */
INL real_t m_rsqrt(real_t x) {
    real_t y = __builtin_ia32_rsqrtps256(x);
    return y * (1.5f - (0.5f * x * y) * y);
}
/* 1/x: 12-bit hardware estimate, one Newton step (relative error < 2e-7) */
INL real_t m_rcp(real_t x) {
    real_t y = __builtin_ia32_rcpps256(x);
    return y * (2.0f - x * y);
}
#else
/* 1/sqrt(x), x > 0: bit-trick estimate (error < 3.5%), three Newton steps */
INL real_t m_rsqrt(real_t x) {
    real_t y = AS_REAL(0x5f3759df - (AS_INT(x) >> 1));
    real_t hx = 0.5f * x;
    y = y * (1.5f - hx * y * y);
    y = y * (1.5f - hx * y * y);
    y = y * (1.5f - hx * y * y);
    return y;
}
/* sqrt of x >= 0 (0 stays 0) */
INL real_t m_sqrt(real_t x) { return x * m_rsqrt(x); }
INL real_t m_rcp(real_t x) { return 1.0f / x; }
#endif

/* 2^x for x <= 126 (the decays' exponents are <= 0; the vortex clamps above): x = n + r,
 * |r| <= 1/2, degree-5 minimax polynomial (relative error 2e-7 in float32), 2^n through the
 * exponent bits, clamped below at 2^-126 (irrelevant here) */
INL real_t m_exp2_neg(real_t x) {
    x = m_max(x, SPLAT(-126.0f));
    real_t fn = x + EXP2_MAGIC;
    real_t scale = AS_REAL(AS_INT(fn) << 23);
    real_t r = x - (fn - EXP2_MAGIC);
    real_t p = 1.3264920562505722e-3f;
    p = p * r + 9.67151578515768e-3f;
    p = p * r + 5.550733208656311e-2f;
    p = p * r + 2.4022242426872253e-1f;
    p = p * r + 6.931470036506653e-1f;
    p = p * r + 1.0f;
    return p * scale;
}

/* nearest integer of any finite y (roundps; else clamped to |y| <= 2^21 first) */
INL real_t m_rint_any(real_t y) {
#ifdef X86_AVX
    return m_rint(y);
#else
    return m_rint(m_min(m_max(y, SPLAT(-2097152.0f)), SPLAT(2097152.0f)));
#endif
}

/* sin(pi r), cos(pi r) for |r| <= 1/2: the degree-9/8 minimax polynomials of sin/cos on
 * [-pi/2, pi/2] with the powers of pi folded in (absolute error < 2e-7) */
INL real_t m_sinpi_poly(real_t r, real_t z) {
    real_t s = 0.07767613232135773f;
    s = s * z - 0.5983081459999084f;
    s = s * z + 2.5500824451446533f;
    s = s * z - 5.167710781097412f;
    s = s * z + 3.1415927410125732f;
    return s * r;
}

INL real_t m_cospi_poly(real_t z) {
    real_t c = 0.22008050978183746f;
    c = c * z - 1.3320937156677246f;
    c = c * z + 4.058451175689697f;
    c = c * z - 4.934795379638672f;
    return c * z + 1.0f;
}

/* sin(pi y): y = n + r, sin(pi y) = (-1)^n sin(pi r) */
INL real_t m_sinpi(real_t y) {
    real_t n = m_rint_any(y);
    real_t r = y - n;
    int_t sign = TO_INT(n) << 31;
    return AS_REAL(AS_INT(m_sinpi_poly(r, r * r)) ^ sign);
}

/* sqrt(2) sin(pi y), sqrt(2) cos(pi y) up to a common sign (-1)^n, for callers that use only
 * the products s*s, s*c (the half-angle rotation): no sign; the sqrt(2) factors are folded
 * into the polynomials (absolute error < 3e-7) */
INL void m_sincospi_r2(real_t y, real_t *s, real_t *c) {
    real_t r = y - m_rint_any(y);
    real_t z = r * r;
    real_t a = 0.10985064506530762f;
    a = a * z - 0.8461354970932007f;
    a = a * z + 3.606361150741577f;
    a = a * z - 7.308246612548828f;
    a = a * z + 4.442883014678955f;
    *s = a * r;
    real_t b = 0.3112408220767975f;
    b = b * z - 1.8838651180267334f;
    b = b * z + 5.739516735076904f;
    b = b * z - 6.978854656219482f;
    *c = b * z + 1.4142135381698608f;
}

/* cbrt of s > 0: y ~ s^(-1/3) from the exponent bits (error < 4%), three division-free
 * Newton steps (quadratic: 3e-3, 2e-5, 1e-9), then cbrt = s y^2. */
INL real_t m_cbrt(real_t s) {
    real_t y = AS_REAL(0x54a2fa8c - TO_INT(TO_REAL(AS_INT(s)) * 0.333333333f));
    real_t s3 = s * 0.333333333f;
    y = y * (1.33333333f - s3 * ((y * y) * y));
    y = y * (1.33333333f - s3 * ((y * y) * y));
    y = y * (1.33333333f - s3 * ((y * y) * y));
    return s * (y * y);
}

#endif

/* s = p . F + F_O (records.py: the tool point's offset is folded into F_O) */
#ifdef HAVE_FMA
#define MAD(a, b, c) m_fma((a), SPLAT(b), (c))
#else
#define MAD(a, b, c) ((a) * (b) + (c))
#endif
INL real_t proj(rec_t r, int f, real_t px, real_t py, real_t pz) {
    return MAD(px, r[f], MAD(py, r[f + 1], MAD(pz, r[f + 2], SPLAT(r[f + 3]))));
}

/* D(x) / coef: exponential 2^(x DL) (DL = k log2 lambda), hyperbolic 1 / (x + DL);
 * signed_: x may be negative (vortex), so the exponent may be positive */
INL real_t decay_shape(rec_t r, real_t x, int signed_) {
    if (r[R_DECAY] != 0.0f) return m_rcp(x + r[R_DL]);
    real_t e = x * r[R_DL];
    if (signed_) e = m_min(e, SPLAT(126.0f));
    return m_exp2_neg(e);
}

/* ------------------------------------------------------------------------------------------
 * the tools; each moves only the lanes where mask is set */

INL void t_sphere(rec_t r, real_t *px, real_t *py, real_t *pz, int_t mask) {
    const float rad = r[R_RADIUS];
    real_t qx = *px - r[R_AX], qy = *py - r[R_AY], qz = *pz - r[R_AZ];
    real_t d2 = qx * qx + qy * qy + qz * qz;
    /* a point exactly at the centre is moved by a tiny jitter first (marble_core.tools) */
    int_t at = d2 <= (1e-24f * rad) * rad;
    qx = SEL(qx, SPLAT(1e-9f * rad), at);
    qy = SEL(qy, SPLAT(0.0f), at);
    qz = SEL(qz, SPLAT(0.0f), at);
    d2 = SEL(d2, SPLAT((1e-18f * rad) * rad), at);
    /* cbrt(d^3 + r^3) / d - 1 = cbrt(1 + r^3 / d^3) - 1 */
    real_t inv_d = m_rsqrt(d2);
    real_t grow = m_cbrt(1.0f + r[R_RADIUS3] * ((inv_d * inv_d) * inv_d)) - 1.0f;
    grow = SEL(SPLAT(0.0f), grow, mask);
    *px += qx * grow;
    *py += qy * grow;
    *pz += qz * grow;
}

/* line (comb = 0) and comb (comb = 1, concentric or rake); distances in units of the
 * spacing k (F_U, F_V are u / k, v / k; DL and COEF absorb k) */
INL void t_line(rec_t r, int comb, real_t *px, real_t *py, real_t *pz, int_t mask) {
    real_t s1 = proj(r, R_FUX, *px, *py, *pz);
    real_t s2 = proj(r, R_FVX, *px, *py, *pz);
    real_t d;
    if (comb && r[R_VARIANT] != 0.0f) {
        real_t t1 = s1 - m_rint(s1); /* tri / k, squared: no abs */
        d = m_sqrt(t1 * t1 + s2 * s2);
    } else {
        d = m_sqrt(s1 * s1 + s2 * s2);
        if (comb) d = m_abs(d - m_rint(d));
    }
    real_t amount = SEL(SPLAT(0.0f), decay_shape(r, d, 0), mask);
    const float c = r[R_COEF];
    *px = MAD(amount, c * r[R_MX], *px);
    *py = MAD(amount, c * r[R_MY], *py);
    *pz = MAD(amount, c * r[R_MZ], *pz);
}

/* rotation by theta about the axis (A, m) of the point with frame coordinates (s1, s2)
 * (e = s1 u + s2 v): y = theta / (2 pi), sh, ch = sqrt(2) sin, cos(theta / 2) (a common
 * sign drops out), R e - e = -sh (sh s1 + ch s2) u + sh (ch s1 - sh s2) v; y = 0 moves
 * nothing */
INL void rotate_frame(rec_t r, real_t s1, real_t s2, real_t y,
                      real_t *px, real_t *py, real_t *pz) {
    real_t sh, ch;
    m_sincospi_r2(y, &sh, &ch);
    real_t a = sh * (sh * s1 + ch * s2);
    real_t b = sh * (ch * s1 - sh * s2);
    *px = MAD(b, r[R_VX], MAD(a, -r[R_UX], *px));
    *py = MAD(b, r[R_VY], MAD(a, -r[R_UY], *py));
    *pz = MAD(b, r[R_VZ], MAD(a, -r[R_UZ], *pz));
}

/* shell (signed_ = 0) and vortex (signed_ = 1), spherical or cylindrical */
INL void t_shell(rec_t r, int signed_, real_t *px, real_t *py, real_t *pz, int_t mask) {
    real_t s1 = proj(r, R_FUX, *px, *py, *pz);
    real_t s2 = proj(r, R_FVX, *px, *py, *pz);
    real_t d2 = s1 * s1 + s2 * s2;
    if (r[R_VARIANT] == 0.0f) {
        real_t t = proj(r, R_FMX, *px, *py, *pz);
        d2 = t * t + d2;
    }
    /* d = 0 (the point on A or on the axis): s1 = s2 = 0, any finite angle leaves it */
    d2 = m_max(d2, SPLAT(1e-30f));
    real_t inv_d = m_rsqrt(d2);
    real_t x = d2 * inv_d - r[R_RADIUS];
    if (!signed_) x = m_abs(x);
    real_t y = decay_shape(r, x, signed_) * (inv_d * r[R_COEF]);
    y = SEL(SPLAT(0.0f), y, mask);
    rotate_frame(r, s1, s2, y, px, py, pz);
}

INL void t_wave(rec_t r, real_t *px, real_t *py, real_t *pz, int_t mask) {
    /* arguments / pi: F_U = u f0 / pi, F_V = v f1 / pi, phases folded into the offsets */
    real_t x = proj(r, R_FUX, *px, *py, *pz);
    real_t y = proj(r, R_FVX, *px, *py, *pz);
    real_t g;
    if (r[R_VARIANT] != 0.0f) {
        g = r[R_AMP0] * m_sinpi(m_sqrt(x * x + y * y) + r[R_PHI]);
    } else {
        g = r[R_AMP0] * m_sinpi(x) + r[R_AMP1] * m_sinpi(y);
    }
    g = SEL(SPLAT(0.0f), g, mask);
    *px = MAD(g, r[R_MX], *px);
    *py = MAD(g, r[R_MY], *py);
    *pz = MAD(g, r[R_MZ], *pz);
}

INL void t_weld(rec_t r, real_t *px, real_t *py, real_t *pz, int_t mask) {
    real_t t = proj(r, R_FMX, *px, *py, *pz);
    real_t s1 = proj(r, R_FUX, *px, *py, *pz);
    real_t s2 = proj(r, R_FVX, *px, *py, *pz);
    real_t y = SEL(SPLAT(0.0f), r[R_COEF] * m_abs(t), mask);
    rotate_frame(r, s1, s2, y, px, py, pz);
}

/* ------------------------------------------------------------------------------------------ */

/* Each applied step streams every lane group of the work-item from src (pos_in for the first
 * applied step, pos_out after it) through the tool and back to pos_out, one group at a time,
 * with the group in registers. Private arrays holding every group across the step loop stay
 * in memory (the compiler does not promote arrays indexed in a loop over groups inside the
 * type switch) and serialise a one-step history's memory traffic with its arithmetic:
 * streaming measured 1.35x faster on PoCL (2 cores) at K = 1 (the drag of the last step) and
 * 1.04-1.06x at K = 10 and 50, bit-identical.
 * The group's birth mask is reloaded per step only when some lane is born after it. */
#define STEP_GROUPS(call)                                                                 \
    for (int g = 0; g < GROUPS; ++g) {                                                    \
        const int i = base + g * LANES;                                                   \
        real_t x = LOADF(src, i);                                                         \
        real_t y = LOADF(src + stride, i);                                                \
        real_t z = LOADF(src + 2 * stride, i);                                            \
        const int_t mask = k >= bmax ? (int_t)(-1) : (int_t)(LOADI(birth, i) <= k);       \
        call;                                                                             \
        STOREF(x, pos_out, i);                                                            \
        STOREF(y, pos_out + stride, i);                                                   \
        STOREF(z, pos_out + 2 * stride, i);                                               \
    }                                                                                     \
    break;

/* (restrict on birth and records gained 3% at K = 10 but made PoCL's first-launch compile
 * 0.4 s slower: left out for the cold start) */
__kernel void deform_history(__global const float *pos_in, __global float *pos_out,
                             __global const int *birth, __global const float *records,
                             const int k0, const int k1, const int n, const int stride) {
    const int base = (int)get_global_id(0) * SPAN;
    if (base >= n) return;
    int bmin = 0, bmax = 0;
    if (birth) {
        bmin = 0x7fffffff;
        for (int g = 0; g < GROUPS; ++g) {
            const int_t b = LOADI(birth, base + g * LANES);
#if LANES == 8
            int4 lo4 = SEL(b.lo, b.hi, b.hi < b.lo);
            int2 lo2 = SEL(lo4.lo, lo4.hi, lo4.hi < lo4.lo);
            bmin = IMIN(bmin, IMIN(lo2.x, lo2.y));
            int4 hi4 = SEL(b.lo, b.hi, b.hi > b.lo);
            int2 hi2 = SEL(hi4.lo, hi4.hi, hi4.hi > hi4.lo);
            bmax = IMAX(bmax, IMAX(hi2.x, hi2.y));
#else
            bmin = IMIN(bmin, b);
            bmax = IMAX(bmax, b);
#endif
        }
    }
    __global const float *src = pos_in;
    for (int k = IMAX(k0, bmin); k < k1; ++k) {
        rec_t r = records + k * REC_SIZE;
        if (r[R_ENABLED] == 0.0f) continue;
        switch ((int)r[R_TYPE]) {
        case T_SPHERE: STEP_GROUPS(t_sphere(r, &x, &y, &z, mask))
        case T_LINE: STEP_GROUPS(t_line(r, 0, &x, &y, &z, mask))
        case T_COMB: STEP_GROUPS(t_line(r, 1, &x, &y, &z, mask))
        case T_SHELL: STEP_GROUPS(t_shell(r, 0, &x, &y, &z, mask))
        case T_VORTEX: STEP_GROUPS(t_shell(r, 1, &x, &y, &z, mask))
        case T_WAVE: STEP_GROUPS(t_wave(r, &x, &y, &z, mask))
        case T_WELD: STEP_GROUPS(t_weld(r, &x, &y, &z, mask))
        default: continue;
        }
        src = pos_out;
    }
    /* no step applied: pos_out still needs the input */
    if (src != pos_out) {
        for (int g = 0; g < GROUPS; ++g) {
            const int i = base + g * LANES;
            STOREF(LOADF(src, i), pos_out, i);
            STOREF(LOADF(src + stride, i), pos_out + stride, i);
            STOREF(LOADF(src + 2 * stride, i), pos_out + 2 * stride, i);
        }
    }
}
