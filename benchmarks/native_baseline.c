/*
 * A plain C99 version of udejax.paper_scenario()'s closed loop, one thread:
 * the limit that udejax's own engine is compared against (benchmarks/run.py).
 *
 * The algorithm is baselines.closed_loop / baselines.rk4_batch: B rollouts
 * that differ in a stiffness offset dK [N/m] (K_d(t) = 10 sin(pi t/2) + 20 + dK),
 * classic RK4 at a fixed step, the whole trajectory recorded every
 * `record_every` steps. Like baselines.py, and unlike udejax, the wall law is
 * evaluated as written at each stage: a contact switch inside a step is not
 * located, so this is an upper bound on speed, and it agrees with udejax to
 * rounding only before the first contact (t ~ 1.59 s in the paper scenario).
 * It has no divergence check either.
 *
 * What makes it fast, in the ways udejax's kernel (udejax/_engine/kernel.py)
 * is fast, so that the comparison is between implementations of the same
 * arithmetic:
 *  - structure of arrays: members are processed in chunks of CHUNK, each
 *    state component a contiguous array of CHUNK doubles, and every loop runs
 *    over the members of a chunk, so that the compiler vectorises it. A chunk
 *    runs over the whole horizon before the next one starts; its state, stage
 *    derivatives and sin/cos stay in L1.
 *  - sharing: the reference (28) and the schedules (29)-(31) are the same for
 *    every member at a given time, so they are evaluated once per stage time
 *    (t, t + dt/2, t + dt; the end of one step is the start of the next).
 *  - fewer transcendentals: sin and cos of a joint angle come from one range
 *    reduction and two polynomials (sin_cos); the later RK4 stages shift the
 *    step's sin/cos by a series instead of evaluating them again
 *    (sincos_shift); sin/cos of q1 + q2 follow by angle addition. libm's sin
 *    and cos would not vectorise, and cost several times as much.
 *  - the records (20 doubles per member and sample) are a by-product of the
 *    first stage of the step that starts at the sample time, as udejax's are
 *    of an evaluation of its right-hand side there.
 *
 * The state of a member is (q1, q2, qdot1, qdot2, z1, z2) [rad, rad/s, N];
 * the UDE law is (16) with the first-order filter T = 0.01 s, whose per-axis
 * realization (udejax's ude_blocks) is
 *     u1 = f + M_d xdd_d - C_d (xdot - xdot_d) - K_d (x - x_d),
 *     zdot = u1 / T,   F = (M_x0 / M_d) (z + u1 - M_d xdot / T).
 * The arithmetic follows udejax's kernel term by term, so that the two agree
 * to rounding (about 1e-14 m over 1 s).
 */

#include <math.h>

/* Members per chunk: 64 x 8 bytes per component. */
#define CHUNK 64

/* Table I arm [kg, m, kg m^2, m/s^2], centres of mass at l_i / 2. */
#define M1 2.00
#define M2 0.85
#define L1 1.00
#define L2 0.80
#define I1 0.500
#define I2 0.136
#define GRAV 9.81
#define LC1 (L1 / 2)
#define LC2 (L2 / 2)
/* The terms of (1), as kernel.arm_constants writes them (no payload, no
 * joint friction): M11 = M11_0 + 2 H0 cos q2, M12 = M22 + H0 cos q2. */
#define M22 (M2 * (LC2 * LC2) + I2)
#define M11_0 (M1 * (LC1 * LC1) + I1 + M2 * (L1 * L1) + M22)
#define H0 (L1 * (M2 * LC2))
#define G1 ((M1 * LC1 + M2 * L1) * GRAV)
#define G2 ((M2 * LC2) * GRAV)
/* Frictionless compliant wall x1 = WALL_X [m, N/m, N s/m]. */
#define WALL_X 1.16
#define WALL_K 1000.0
#define WALL_B 1.0
/* Circle (28) [m, m, m, rad/s]. */
#define CX 1.0
#define CY 1.0
#define RADIUS 0.2
#define OMEGA 1.5707963267948966 /* pi / 2 */
/* Controller: filter time constant [s], nominal inertia [kg]; schedules
 * a sin(omega t) + b of M_d [kg], C_d [N s/m] and K_d [N/m] (its offset
 * plus dK per member). */
#define T_FILTER 0.01
#define INV_T (1.0 / T_FILTER)
#define MX0 0.15
#define MD_A 0.0005
#define MD_B 0.001
#define CD_A 0.5
#define CD_B 1.0
#define KD_A 10.0
#define KD_B 20.0
/* Initial pose [rad], at rest. */
#define Q0_1 1.5707963267948966
#define Q0_2 (-1.5707963267948966)

/* The record of one member and sample: 20 doubles, in this order. */
enum {
    R_Q1, R_Q2, R_W1, R_W2, R_X1, R_X2, R_V1, R_V2, R_XD1, R_XD2, R_VD1, R_VD2,
    R_F1, R_F2, R_FC1, R_FC2, R_TAU1, R_TAU2, R_Z1, R_Z2, N_REC
};

#define INLINE static inline __attribute__((always_inline))

/* ------------------------------------------------------------------ sin/cos */

/* pi/2 in two parts (kernel._PIO2_HI/_LO): k * PIO2_HI is exact for
 * |k| < 2^20, so r = x - k pi/2 keeps its accuracy. */
#define PIO2_HI 1.5707963267341256
#define PIO2_LO 6.077100506506192e-11
#define TWO_OVER_PI 0.6366197723675814
/* Adding and subtracting 1.5 * 2^52 rounds a double of magnitude below 2^51
 * to the nearest integer, ties to even (like jnp.round), without a call to
 * rint, which would not vectorise without SSE4.1. Valid because the flags
 * keep IEEE semantics (no -ffast-math). */
#define ROUND_MAGIC 6755399441055744.0

/* (sin x, cos x) to within a few ulp for |x| < 1e4 (kernel.sin_cos): one
 * reduction to r = x - k pi/2, |r| <= pi/4, then sin r / r - 1 and cos r - 1
 * by their Taylor series in r^2, to r^15 and r^16 (truncation below 1e-16),
 * and the quadrant k mod 4 picks signs and swaps, all without branches. */
INLINE void sin_cos(double x, double *s_out, double *c_out)
{
    double k = (x * TWO_OVER_PI + ROUND_MAGIC) - ROUND_MAGIC;
    double r = (x - k * PIO2_HI) - k * PIO2_LO;
    double z = r * r;
    double ps = -1.0 / 1307674368000.0;               /* -1/15! */
    ps = ps * z + 1.0 / 6227020800.0;                  /* 1/13! */
    ps = ps * z - 1.0 / 39916800.0;                    /* -1/11! */
    ps = ps * z + 1.0 / 362880.0;                      /* 1/9! */
    ps = ps * z - 1.0 / 5040.0;                        /* -1/7! */
    ps = ps * z + 1.0 / 120.0;                         /* 1/5! */
    ps = ps * z - 1.0 / 6.0;                           /* -1/3! */
    double pc = 1.0 / 20922789888000.0;                /* 1/16! */
    pc = pc * z - 1.0 / 87178291200.0;                 /* -1/14! */
    pc = pc * z + 1.0 / 479001600.0;                   /* 1/12! */
    pc = pc * z - 1.0 / 3628800.0;                     /* -1/10! */
    pc = pc * z + 1.0 / 40320.0;                       /* 1/8! */
    pc = pc * z - 1.0 / 720.0;                         /* -1/6! */
    pc = pc * z + 1.0 / 24.0;                          /* 1/4! */
    pc = pc * z - 1.0 / 2.0;                           /* -1/2! */
    double s = r + r * z * ps;
    double c = 1.0 + z * pc;
    /* k mod 4 as a double in {-2, -1, 0, 1, 2} (-2 == 2 and -1 == 3 mod 4):
     * k - 4 round(k / 4), exact for integral k. */
    double quarter = k * 0.25;
    double quadrant = k - 4.0 * ((quarter + ROUND_MAGIC) - ROUND_MAGIC);
    double aq = fabs(quadrant);
    *s_out = quadrant == 0.0 ? s : quadrant == 1.0 ? c : aq == 2.0 ? -s : -c;
    *c_out = quadrant == 0.0 ? c : quadrant == 1.0 ? -s : aq == 2.0 ? -c : s;
}

/* (sin, cos) of a + d from (s, c) = (sin a, cos a) (kernel.sincos_shift):
 * angle addition, with sin d and cos d by their Taylor series to d^9 and
 * d^10 (truncation below |d|^11 / 11!, under 1e-18 for |d| <= 0.1 rad; a
 * stage turns a joint by dt qdot, about 1e-4 rad here). Multiplications by
 * 1/n! instead of divisions: a division is several times the cost. */
INLINE void sincos_shift(double s, double c, double d, double *s_out, double *c_out)
{
    double d2 = d * d;
    double sd = d * (1.0 - d2 * (1.0 / 6.0 - d2 * (1.0 / 120.0 - d2 * (1.0 / 5040.0 - d2 * (1.0 / 362880.0)))));
    double cd = 1.0 - d2 * (1.0 / 2.0 - d2 * (1.0 / 24.0 - d2 * (1.0 / 720.0 - d2 * (1.0 / 40320.0
                                                                                       - d2 * (1.0 / 3628800.0)))));
    *s_out = s * cd + c * sd;
    *c_out = c * cd - s * sd;
}

/* ------------------------------------------------------------- time terms */

/* What depends on time alone, shared by every member: the reference
 * x_d [m], xdot_d [m/s], xdd_d [m/s^2], and the schedules M_d [kg],
 * M_x0 / M_d [-], C_d [N s/m], and K_d's sinusoid without its offset
 * (KD_A sin(omega t) [N/m]; the offset, with dK, is per member). */
typedef struct {
    double xd1, xd2, vd1, vd2, ad1, ad2, md, gain, cd, kd_sin;
} Terms;

static void time_terms(double t, Terms *T)
{
    double wt = OMEGA * t;
    double s = sin(wt), c = cos(wt);
    T->xd1 = CX + RADIUS * -c;
    T->xd2 = CY + RADIUS * s;
    T->vd1 = RADIUS * OMEGA * s;
    T->vd2 = RADIUS * OMEGA * c;
    T->ad1 = RADIUS * OMEGA * OMEGA * c;
    T->ad2 = -RADIUS * OMEGA * OMEGA * s;
    T->md = MD_A * s + MD_B;
    T->gain = MX0 * (1.0 / T->md);
    T->cd = CD_A * s + CD_B;
    T->kd_sin = KD_A * s;
}

/* -------------------------------------------------------------- the stage */

/* The state, or one stage's derivative, of the members of a chunk. */
typedef struct {
    double q1[CHUNK], q2[CHUNK], w1[CHUNK], w2[CHUNK], z1[CHUNK], z2[CHUNK];
} Chunk;

/* sin and cos of both joint angles at the start of a step. */
typedef struct {
    double s1[CHUNK], c1[CHUNK], s2[CHUNK], c2[CHUNK];
} Trig;

/* One RK4 stage for members 0..m-1 of a chunk: kout = ydot at the stage
 * state v = y + h kprev at the time of `T`.
 *
 * kprev == NULL is the first stage (v = y): sin/cos are evaluated and kept
 * in `trig` for the later stages, which shift them by h * qdot instead.
 * rec != NULL (first stage only) also writes the 20 recorded quantities of
 * each member into rec[field][member]. Always inlined, so that the tests on
 * kprev and rec fold away at each call and the loop has no branch. */
INLINE void stage(const Terms *restrict T, const double *restrict kd_off, const Chunk *restrict y,
                  const Chunk *restrict kprev, double h, Trig *restrict trig, Chunk *restrict kout,
                  double (*restrict rec)[CHUNK], int m)
{
    for (int j = 0; j < m; j++) {
        double q1, q2, w1, w2, z1, z2, s1, c1, s2, c2;
        if (kprev == 0) {
            q1 = y->q1[j]; q2 = y->q2[j]; w1 = y->w1[j]; w2 = y->w2[j]; z1 = y->z1[j]; z2 = y->z2[j];
            sin_cos(q1, &s1, &c1);
            sin_cos(q2, &s2, &c2);
            trig->s1[j] = s1; trig->c1[j] = c1; trig->s2[j] = s2; trig->c2[j] = c2;
        } else {
            double d1 = h * kprev->q1[j], d2 = h * kprev->q2[j];
            q1 = y->q1[j] + d1; q2 = y->q2[j] + d2;
            w1 = y->w1[j] + h * kprev->w1[j]; w2 = y->w2[j] + h * kprev->w2[j];
            z1 = y->z1[j] + h * kprev->z1[j]; z2 = y->z2[j] + h * kprev->z2[j];
            sincos_shift(trig->s1[j], trig->c1[j], d1, &s1, &c1);
            sincos_shift(trig->s2[j], trig->c2[j], d2, &s2, &c2);
        }
        /* Kinematics: x, the Jacobian [[-x2, j12], [x1, j22]] and xdot. */
        double s12 = s1 * c2 + c1 * s2, c12 = c1 * c2 - s1 * s2;
        double a12 = L2 * c12, b12 = L2 * s12;
        double x1 = L1 * c1 + a12, x2 = L1 * s1 + b12;
        double j12 = -b12, j22 = a12;
        double v1 = -x2 * w1 + j12 * w2, v2 = x1 * w1 + j22 * w2;
        /* Wall: push-only Kelvin-Voigt, frictionless, f = (-f_n, 0). */
        double depth = x1 - WALL_X;
        double push = WALL_K * depth + WALL_B * v1;
        double f1 = ((depth > 0.0) & (push > 0.0)) ? -push : 0.0;
        /* UDE law (16), first-order filter, per axis. */
        double kd = T->kd_sin + kd_off[j];
        double u1 = f1 + T->md * T->ad1 - T->cd * (v1 - T->vd1) - kd * (x1 - T->xd1);
        double u2 = T->md * T->ad2 - T->cd * (v2 - T->vd2) - kd * (x2 - T->xd2);
        double F1 = T->gain * (z1 + (u1 + -INV_T * (T->md * v1)));
        double F2 = T->gain * (z2 + (u2 + -INV_T * (T->md * v2)));
        /* Plant (1): M qdd = J^T (F + f) - C qdot - G, M by Cramer's rule. */
        double p1 = F1 + f1;
        double t1 = -x2 * p1 + x1 * F2, t2 = j12 * p1 + j22 * F2;
        double hc = H0 * s2;
        double r1 = t1 + hc * w2 * (2.0 * w1 + w2) - G1 * c1 - G2 * c12;
        double r2 = t2 - hc * w1 * w1 - G2 * c12;
        double m12 = M22 + H0 * c2;
        double m11 = M11_0 + 2.0 * H0 * c2;
        double inv_det = 1.0 / (m11 * M22 - m12 * m12);
        kout->q1[j] = w1;
        kout->q2[j] = w2;
        kout->w1[j] = (M22 * r1 - m12 * r2) * inv_det;
        kout->w2[j] = (m11 * r2 - m12 * r1) * inv_det;
        kout->z1[j] = INV_T * u1;
        kout->z2[j] = INV_T * u2;
        if (rec) {
            rec[R_Q1][j] = q1; rec[R_Q2][j] = q2; rec[R_W1][j] = w1; rec[R_W2][j] = w2;
            rec[R_X1][j] = x1; rec[R_X2][j] = x2; rec[R_V1][j] = v1; rec[R_V2][j] = v2;
            rec[R_XD1][j] = T->xd1; rec[R_XD2][j] = T->xd2; rec[R_VD1][j] = T->vd1; rec[R_VD2][j] = T->vd2;
            rec[R_F1][j] = f1; rec[R_F2][j] = 0.0; rec[R_FC1][j] = F1; rec[R_FC2][j] = F2;
            /* The control torque J^T F alone, as udejax records tau. */
            rec[R_TAU1][j] = -x2 * F1 + x1 * F2; rec[R_TAU2][j] = j12 * F1 + j22 * F2;
            rec[R_Z1][j] = z1; rec[R_Z2][j] = z2;
        }
    }
}

/* The chunk's records, rec[field][member], into out: (B, n_rec, N_REC)
 * at sample `n` of members first..first+m-1. A strided scatter, once per
 * `record_every` steps. */
static void store_records(double (*rec)[CHUNK], long first, int m, long n_rec, long n, double *out)
{
    for (int j = 0; j < m; j++) {
        double *dst = out + ((first + j) * n_rec + n) * N_REC;
        for (int f = 0; f < N_REC; f++)
            dst[f] = rec[f][j];
    }
}

/* Members first..first+m-1 (m <= CHUNK) over n_blocks * record_every steps.
 * Always inlined so that the full chunks get a copy with m == CHUNK, whose
 * loops need no remainder. */
INLINE void run_chunk(const double *dk, long first, int m, long n_blocks, long record_every, double dt,
                      double *out)
{
    Chunk y, k1, k2, k3, k4;
    Trig trig;
    double kd_off[CHUNK];
    double rec[N_REC][CHUNK];
    Terms t_start, t_mid, t_end;
    const double half = 0.5 * dt, sixth = dt / 6.0;
    const long n_rec = n_blocks + 1;

    for (int j = 0; j < m; j++) {
        y.q1[j] = Q0_1; y.q2[j] = Q0_2; y.w1[j] = 0.0; y.w2[j] = 0.0; y.z1[j] = 0.0; y.z2[j] = 0.0;
        kd_off[j] = KD_B + dk[first + j];
    }
    time_terms(0.0, &t_start);
    for (long b = 0; b < n_blocks; b++) {
        for (long i = 0; i < record_every; i++) {
            long n = b * record_every + i;
            /* Stage times as udejax forms them: (n + c) dt. */
            time_terms(((double)n + 0.5) * dt, &t_mid);
            time_terms((double)(n + 1) * dt, &t_end);
            if (i == 0) {
                stage(&t_start, kd_off, &y, 0, 0.0, &trig, &k1, rec, m);
                store_records(rec, first, m, n_rec, b, out);
            } else {
                stage(&t_start, kd_off, &y, 0, 0.0, &trig, &k1, 0, m);
            }
            stage(&t_mid, kd_off, &y, &k1, half, &trig, &k2, 0, m);
            stage(&t_mid, kd_off, &y, &k2, half, &trig, &k3, 0, m);
            stage(&t_end, kd_off, &y, &k3, dt, &trig, &k4, 0, m);
            /* y += dt/6 (k1 + 2 k2 + 2 k3 + k4), summed as udejax sums it. */
            for (int j = 0; j < m; j++) {
                y.q1[j] += sixth * (k1.q1[j] + 2.0 * k2.q1[j] + 2.0 * k3.q1[j] + k4.q1[j]);
                y.q2[j] += sixth * (k1.q2[j] + 2.0 * k2.q2[j] + 2.0 * k3.q2[j] + k4.q2[j]);
                y.w1[j] += sixth * (k1.w1[j] + 2.0 * k2.w1[j] + 2.0 * k3.w1[j] + k4.w1[j]);
                y.w2[j] += sixth * (k1.w2[j] + 2.0 * k2.w2[j] + 2.0 * k3.w2[j] + k4.w2[j]);
                y.z1[j] += sixth * (k1.z1[j] + 2.0 * k2.z1[j] + 2.0 * k3.z1[j] + k4.z1[j]);
                y.z2[j] += sixth * (k1.z2[j] + 2.0 * k2.z2[j] + 2.0 * k3.z2[j] + k4.z2[j]);
            }
            t_start = t_end;
        }
    }
    /* The last sample: the state after the last step, evaluated as a first
     * stage (its derivative is not needed). */
    stage(&t_start, kd_off, &y, 0, 0.0, &trig, &k1, rec, m);
    store_records(rec, first, m, n_rec, n_blocks, out);
}

/* ------------------------------------------------------------- the entry */

/* B = `batch` rollouts of the paper scenario with stiffness offsets
 * dk: (B,) [N/m], RK4 at step dt [s] over n_steps // record_every blocks of
 * record_every steps (like udejax, a last partial block is not run), from
 * q = (pi/2, -pi/2) at rest with z = 0.
 *
 * out: (B, N, 20) doubles, N = n_steps // record_every + 1 samples (the
 * initial state first, then the state after each block): per member and
 * sample q (2) [rad], qdot (2) [rad/s], x (2) [m], xdot (2) [m/s], x_d (2)
 * [m], xdot_d (2) [m/s], f (2) [N], F (2) [N], tau = J^T F (2) [N m],
 * z (2) [N]. Returns 0, or -1 for invalid arguments. */
int udejax_baseline_rk4(const double *dk, long batch, long n_steps, double dt, long record_every,
                        double *out)
{
    if (batch < 0 || n_steps < 0 || record_every < 1 || !(dt > 0.0) || (batch > 0 && (!dk || !out)))
        return -1;
    long n_blocks = n_steps / record_every;
    for (long first = 0; first < batch; first += CHUNK) {
        long left = batch - first;
        if (left >= CHUNK)
            run_chunk(dk, first, CHUNK, n_blocks, record_every, dt, out);
        else
            run_chunk(dk, first, (int)left, n_blocks, record_every, dt, out);
    }
    return 0;
}

/* Members per chunk, for the Python side's report. */
int udejax_baseline_chunk(void)
{
    return CHUNK;
}
