// The fast path's closed loop in C++: RK4 of Table I's arm under the UDE
// laws (16) and (17) or the computed-torque baseline, against the paper's
// wall, with contact switches located inside a step. The third copy of the
// closed loop (docs/architecture.md's table names each formula's place in
// all three); udejax/_engine/kernel.py and events.py are the JAX copy this
// one follows operation for operation, and tests/test_native.py ties them.
//
// One source, templated on the scalar type, gives
//   - the primal, with `double`, in vectors of one hardware register of
//     members (eight with AVX-512, four without: GCC's vector extensions,
//     structure of arrays, every operation elementwise), and
//   - forward-mode tangents, with `Dual`, one tangent direction per member
//     (udejax's jvp rules seed one direction per batch member).
// A block of steps is integrated in vector form; a member in which some
// step may have crossed a contact switch redoes the block alone, in scalar
// form, with each step split at its switches (events.py's `resolve`). So
// every member's result is what it would get in a rollout of its own, to
// rounding (a member in a vector and alone differ by ~1e-15 m).
//
// Exposed through XLA's typed FFI as two handlers, `udejax_rollout` and
// `udejax_rollout_jvp`; udejax/_engine/native.py packs the inputs.

#include <cmath>
#include <cstdlib>
#include <cstdint>
#include <cstring>
#include <utility>
#include <vector>

#if defined(__linux__)
#include <sys/mman.h>
#endif

#include "xla/ffi/api/ffi.h"

// Inlined into their callers whatever GCC's size heuristics say: left as
// calls, these pass their vectors through memory, which cost about a third
// of a step (measured with perf on a batch of 256).
#define HOT __attribute__((always_inline)) inline

namespace ffi = xla::ffi;

namespace {

// ------------------------------------------------------------------ scalars

// Members per vector: one hardware register of doubles. GCC's vectors of
// two registers (16 members on AVX-512) ran 1.8x slower at B = 64, and a
// pair of one-register vectors stepped together 2-3 % faster, not worth
// its code (benchmarks/engine.py's workloads); -DUDEJAX_W=n overrides.
#ifndef UDEJAX_W
#if defined(__AVX512F__)
#define UDEJAX_W 8
#else
#define UDEJAX_W 4
#endif
#endif
constexpr int W = UDEJAX_W;
typedef double v4 __attribute__((vector_size(8 * W)));
using m4 = decltype(v4{} < v4{});  // lane masks: all bits set or clear

template <class S>
struct Dual {
  S v, d;  // value and tangent
};

// Traits: the primal type S, the mask type M and the lane count.
template <class T> struct Tr;
template <> struct Tr<double> { using S = double; using M = bool; static constexpr int lanes = 1; };
template <> struct Tr<v4> { using S = v4; using M = m4; static constexpr int lanes = W; };
template <class S_> struct Tr<Dual<S_>> {
  using S = S_; using M = typename Tr<S_>::M; static constexpr int lanes = Tr<S_>::lanes;
};

template <class T> using SOf = typename Tr<T>::S;
template <class T> struct IsDual : std::false_type {};
template <class S> struct IsDual<Dual<S>> : std::true_type {};
template <class T> using MOf = typename Tr<T>::M;

inline double val(double x) { return x; }
inline v4 val(v4 x) { return x; }
template <class S> inline S val(const Dual<S>& x) { return x.v; }

template <class S> inline Dual<S> operator+(Dual<S> a, Dual<S> b) { return {a.v + b.v, a.d + b.d}; }
template <class S> inline Dual<S> operator-(Dual<S> a, Dual<S> b) { return {a.v - b.v, a.d - b.d}; }
template <class S> inline Dual<S> operator-(Dual<S> a) { return {-a.v, -a.d}; }
template <class S> inline Dual<S> operator*(Dual<S> a, Dual<S> b) { return {a.v * b.v, a.d * b.v + a.v * b.d}; }
template <class S> inline Dual<S> operator/(Dual<S> a, Dual<S> b) {
  S q = a.v / b.v;
  return {q, (a.d - q * b.d) / b.v};
}
// With a constant (a double, or the primal type).
template <class S> inline Dual<S> operator+(Dual<S> a, double b) { return {a.v + b, a.d}; }
template <class S> inline Dual<S> operator+(double a, Dual<S> b) { return {a + b.v, b.d}; }
template <class S> inline Dual<S> operator-(Dual<S> a, double b) { return {a.v - b, a.d}; }
template <class S> inline Dual<S> operator-(double a, Dual<S> b) { return {a - b.v, -b.d}; }
template <class S> inline Dual<S> operator*(Dual<S> a, double b) { return {a.v * b, a.d * b}; }
template <class S> inline Dual<S> operator*(double a, Dual<S> b) { return {a * b.v, a * b.d}; }
template <class S> inline Dual<S> operator/(Dual<S> a, double b) { return {a.v / b, a.d / b}; }
template <class S> inline Dual<S> operator/(double a, Dual<S> b) {
  S q = a / b.v;
  return {q, -q * b.d / b.v};
}

// Comparisons read values only; they give a lane mask.
template <class S> inline auto operator<(Dual<S> a, Dual<S> b) { return a.v < b.v; }
template <class S> inline auto operator>(Dual<S> a, Dual<S> b) { return a.v > b.v; }
template <class S> inline auto operator<=(Dual<S> a, Dual<S> b) { return a.v <= b.v; }
template <class S> inline auto operator<(Dual<S> a, double b) { return a.v < b; }
template <class S> inline auto operator>(Dual<S> a, double b) { return a.v > b; }
template <class S> inline auto operator<=(Dual<S> a, double b) { return a.v <= b; }

inline double sel(bool m, double a, double b) { return m ? a : b; }
inline v4 sel(m4 m, v4 a, v4 b) { return m ? a : b; }
template <class S, class M> inline Dual<S> sel(M m, Dual<S> a, Dual<S> b) { return {sel(m, a.v, b.v), sel(m, a.d, b.d)}; }

inline bool mnot(bool m) { return !m; }
inline m4 mnot(m4 m) { return ~m; }
inline bool any(bool m) { return m; }
inline bool any(m4 m) {
  long acc = 0;
  for (int l = 0; l < W; ++l) acc |= m[l];
  return acc != 0;
}
inline bool lane_true(bool m, int) { return m; }
inline bool lane_true(m4 m, int l) { return m[l] != 0; }
// A mask from its lanes' truth (the other way round).
template <class M> inline M mask_of(const bool* b);
template <> inline bool mask_of<bool>(const bool* b) { return b[0]; }
template <> inline m4 mask_of<m4>(const bool* b) {
  m4 m;
  for (int l = 0; l < W; ++l) m[l] = b[l] ? -1L : 0L;
  return m;
}

// Whether a and b are equal in every lane (and, for duals, in their tangents too).
inline bool identical(double a, double b) { return a == b; }
inline bool identical(v4 a, v4 b) {
  for (int l = 0; l < W; ++l)
    if (!(a[l] == b[l])) return false;
  return true;
}
template <class S> inline bool identical(const Dual<S>& a, const Dual<S>& b) {
  return identical(a.v, b.v) && identical(a.d, b.d);
}

template <class T> inline T constant(double c) {
  if constexpr (std::is_same_v<T, double>) {
    return c;
  } else if constexpr (std::is_same_v<T, v4>) {
    v4 v;
    for (int l = 0; l < W; ++l) v[l] = c;
    return v;
  } else {
    return {constant<SOf<T>>(c), constant<SOf<T>>(0.0)};
  }
}

// Lane l of a vector quantity, as its scalar type, and back.
inline double lane(v4 x, int l) { return x[l]; }
inline Dual<double> lane(const Dual<v4>& x, int l) { return {x.v[l], x.d[l]}; }
inline void set_lane(v4& x, int l, double v) { x[l] = v; }
inline void set_lane(Dual<v4>& x, int l, const Dual<double>& v) { x.v[l] = v.v; x.d[l] = v.d; }

// Elementwise functions that the vector type lacks, lane by lane.
inline double tanh_(double x) { return std::tanh(x); }
inline v4 tanh_(v4 x) {
  for (int l = 0; l < W; ++l) x[l] = std::tanh(x[l]);
  return x;
}
template <class S> inline Dual<S> tanh_(Dual<S> x) {
  S t = tanh_(x.v);
  return {t, (1.0 - t * t) * x.d};
}

// _wall.contact_mode: the law where mode < 0, else mode > 0.
inline bool sel_mask(double mode, bool law) { return mode < 0 ? law : mode > 0; }
inline m4 sel_mask(v4 mode, m4 law) { return (mode < 0.0) ? law : (mode > 0.0); }
inline bool sel_m(bool m, bool a, bool b) { return m ? a : b; }
inline m4 sel_m(m4 m, m4 a, m4 b) { return (m & a) | (~m & b); }

template <class T> bool nonzero_anywhere(T x) {
  if constexpr (std::is_same_v<T, double>) {
    return x != 0.0;
  } else if constexpr (std::is_same_v<T, v4>) {
    return any(x != 0.0);
  } else {
    return nonzero_anywhere(x.v) || nonzero_anywhere(x.d);
  }
}

// ------------------------------------------------------------ sin and cos
//
// kernel.sin_cos: one reduction to r = x - k π/2, |r| <= π/4, serves both,
// each a polynomial in r² (to r¹⁵ and r¹⁶). Accurate to 3e-15 for
// |x| < 1e4; kernel.py states why it replaces libm's.

constexpr double kPio2Hi = 1.5707963267341256;
constexpr double kPio2Lo = 6.077100506506192e-11;
constexpr double kSin[7] = {-1.0 / 6, 1.0 / 120, -1.0 / 5040, 1.0 / 362880, -1.0 / 39916800,
                            1.0 / 6227020800.0, -1.0 / 1307674368000.0};
constexpr double kCos[8] = {-1.0 / 2, 1.0 / 24, -1.0 / 720, 1.0 / 40320, -1.0 / 3628800,
                            1.0 / 479001600, -1.0 / 87178291200.0, 1.0 / 20922789888000.0};
// x + 1.5·2^52 - 1.5·2^52 rounds x to the nearest integer, ties to even
// (as jnp.round), for |x| < 2^51.
constexpr double kRound = 6755399441055744.0;

template <int K, class S> HOT S horner(const double (&c)[K], S z) {
  S acc = z * 0.0 + c[K - 1];
  for (int i = K - 2; i >= 0; --i) acc = acc * z + c[i];
  return acc;
}

template <class S> HOT void sin_cos_value(S x, S& sin, S& cos) {
  S k = (x * (2 / M_PI) + kRound) - kRound;
  S r = (x - k * kPio2Hi) - k * kPio2Lo;
  S z = r * r;
  S s = r + r * z * horner(kSin, z);
  S c = 1.0 + z * horner(kCos, z);
  if constexpr (std::is_same_v<S, double>) {
    long q = static_cast<long>(k) & 3;
    sin = q == 0 ? s : q == 1 ? c : q == 2 ? -s : -c;
    cos = q == 0 ? c : q == 1 ? -s : q == 2 ? -c : s;
  } else {
    // The same choice as the scalar branch's, in bits: an odd quadrant
    // swaps sin and cos, and bit 1 of q (of q + 1 for cos) flips the sign
    // (negation is a flip of the sign bit, so the results are the same).
    m4 q = __builtin_convertvector(k, m4) & 3;
    m4 odd = (q & 1) != 0;
    v4 base_s = odd ? c : s, base_c = odd ? s : c;
    sin = (v4)((m4)base_s ^ ((q & 2) << 62));
    cos = (v4)((m4)base_c ^ (((q + 1) & 2) << 62));
  }
}

inline void sin_cos(double x, double& s, double& c) { sin_cos_value(x, s, c); }
inline void sin_cos(v4 x, v4& s, v4& c) { sin_cos_value(x, s, c); }
template <class S> inline void sin_cos(const Dual<S>& x, Dual<S>& s, Dual<S>& c) {
  S sv, cv;
  sin_cos_value(x.v, sv, cv);
  s = {sv, cv * x.d};
  c = {cv, -sv * x.d};
}

// sin and cos of x given their values sv, cv, computed elsewhere by
// sin_cos_value: the same numbers, and the same tangents as sin_cos's.
inline void sin_cos_known(double, double sv, double cv, double& s, double& c) { s = sv; c = cv; }
inline void sin_cos_known(v4, double sv, double cv, v4& s, v4& c) { s = constant<v4>(sv); c = constant<v4>(cv); }
template <class S> inline void sin_cos_known(const Dual<S>& x, double sv, double cv, Dual<S>& s, Dual<S>& c) {
  S svv = constant<S>(sv), cvv = constant<S>(cv);
  s = {svv, cvv * x.d};
  c = {cvv, -svv * x.d};
}

// Whether every lane of x has the same value (its first lane's, in `v`).
inline bool uniform(double x, double& v) { v = x; return true; }
inline bool uniform(v4 x, double& v) {
  v = x[0];
  bool same = true;
  for (int l = 1; l < W; ++l) same = same && x[l] == v;
  return same;
}
template <class S> inline bool uniform(const Dual<S>& x, double& v) { return uniform(x.v, v); }

// sin and cos of ω t_h at the half steps t_h = (base + h / 2) dt,
// h = 0 .. 2 stride, into phase[2h], phase[2h + 1]: W time points a vector,
// where the lanes of one member vector would compute the same time point W
// times. The time points are formed as `chunk` forms them, so each value is
// the one sin_cos would give there (tests/test_native.py checks the
// rollouts against the JAX path, which computes every one).
inline void phase_table(double omega, double base, long stride, double dt, double* phase) {
  const long n = 2 * stride + 1;
  for (long h0 = 0; h0 < n; h0 += W) {
    v4 t;
    for (int l = 0; l < W; ++l) t[l] = (base + 0.5 * static_cast<double>(h0 + l < n ? h0 + l : n - 1)) * dt;
    v4 sn, cs;
    sin_cos_value(constant<v4>(omega) * t, sn, cs);
    for (int l = 0; l < W && h0 + l < n; ++l) {
      phase[2 * (h0 + l)] = sn[l];
      phase[2 * (h0 + l) + 1] = cs[l];
    }
  }
}

template <class T> struct Trig { T s1, c1, s2, c2; };

template <class T> inline Trig<T> sincos_of(T q1, T q2) {
  Trig<T> t;
  sin_cos(q1, t.s1, t.c1);
  sin_cos(q2, t.s2, t.c2);
  return t;
}

// kernel.sincos_shift: sin and cos of (q1 + d1, q2 + d2) from those of
// (q1, q2), with sin d and cos d by their Taylor series to d⁹ and d¹⁰.
constexpr double S3 = 1.0 / 6, S5 = 1.0 / 120, S7 = 1.0 / 5040, S9 = 1.0 / 362880;
constexpr double C2 = 1.0 / 2, C4 = 1.0 / 24, C6 = 1.0 / 720, C8 = 1.0 / 40320, C10 = 1.0 / 3628800;

template <class T> inline void rotate(T s, T c, T d, T& sn, T& cn) {
  T d2 = d * d;
  T sd = d * (1.0 - d2 * (S3 - d2 * (S5 - d2 * (S7 - d2 * S9))));
  T cd = 1.0 - d2 * (C2 - d2 * (C4 - d2 * (C6 - d2 * (C8 - d2 * C10))));
  sn = s * cd + c * sd;
  cn = c * cd - s * sd;
}

template <class T> inline Trig<T> shift(const Trig<T>& t, T d1, T d2) {
  Trig<T> o;
  rotate(t.s1, t.c1, d1, o.s1, o.c1);
  rotate(t.s2, t.c2, d2, o.s2, o.c2);
  return o;
}

// ------------------------------------------------------------ the inputs
//
// Each member's inputs are one row of doubles, laid out as native.py's
// `pack` writes them:
//   loop constants (kernel.Constants): l1 l2 m11_0 m22 h0 g1 g2 b1 b2,
//     the wall's position k_w b_w μ 1/v_slip, M_x0 (2), A (n×n, row-major),
//     B (n×m), C (n), D (m), and for the computed-torque baseline the
//     nominal arm's nine;
//   the packed initial state (4 + 2n);
//   the reference circle: centre (2), radius, ω;
//   M_d, C_d, K_d, each by kind: constant: value (2 axes); sinusoid:
//     amplitude, frequency, offset, phase (2 axes each); spline: the knot
//     times (K), values (K per axis), curvature (K per axis).

enum Kind : int64_t { kConstant = 0, kSinusoid = 1, kSpline = 2 };

struct Layout {
  int n, m;       // controller states per axis, filter inputs per axis
  bool ct;        // the computed-torque baseline
  int kind[3];    // M_d, C_d, K_d
  int knots[3];
  long n_blocks, stride;
  int p;          // length of a member's row
  double dt;

  int sched_size(int i) const {
    return kind[i] == kConstant ? 2 : kind[i] == kSinusoid ? 8 : 5 * knots[i];
  }
  int d() const { return 4 + 2 * n; }
  // Where the circle's ω sits in a row (read_member reads it there).
  int omega_at() const { return 16 + n * n + n * m + n + m + (ct ? 9 : 0) + d() + 3; }
  int expected_p() const {
    return 16 + n * n + n * m + n + m + (ct ? 9 : 0) + d() + 4 + sched_size(0) + sched_size(1) +
           sched_size(2);
  }
};

constexpr int NMAX = 6;  // native.py routes larger filters to the JAX path

template <class T> struct ArmK { T l1, l2, m11_0, m22, h0, g1, g2, b1, b2; };

// One lane's type: a vector's scalar, a scalar itself.
template <class T> struct LaneOf { using type = T; };
template <> struct LaneOf<v4> { using type = double; };
template <> struct LaneOf<Dual<v4>> { using type = Dual<double>; };
template <class T> using LaneT = typename LaneOf<T>::type;

// A spline's knots, for one member.
template <class U> struct Spline {
  std::vector<U> times, values[2], curv[2];
};

// A schedule's parameters, per axis. Splines are kept per lane, since a
// lane's interval among the knots is its own.
template <class T> struct Sched {
  int kind = kConstant;
  bool same_axes = false;     // both axes' parameters equal (a scalar schedule): one evaluation serves both
  // A sinusoid on both axes whose sine argument ω t + φ is, in every lane,
  // the circle's ω t (sin_from = 0) or an earlier schedule's (1 + its
  // index): it takes that sine instead of computing the same one again.
  int sin_from = -1;
  T p[4][2];                  // constant: p[0]; sinusoid: amplitude, ω, offset, phase
  Spline<LaneT<T>> lane[W];   // spline: one per lane
};

template <class T> struct Member {
  ArmK<T> arm;
  T wpos, kw, bw, mu, inv_slip;
  T mx0[2];
  T A[NMAX][NMAX], B[NMAX][3], C[NMAX], D[3];
  bool ct = false;
  ArmK<T> model;
  bool friction = false;  // some lane has μ, or its tangent, nonzero
  T y0[4 + 2 * NMAX];
  T cx, cy, radius, omega;
  Sched<T> sched[3];       // M_d, C_d, K_d
};

// Every number of a member, in one order, as `f` maps it (reading,
// taking a lane, dropping tangents).
template <class A, class B, class F> void map_member(const Member<A>& in, Member<B>& out,
                                                     const Layout& L, F f) {
  auto arm = [&](const ArmK<A>& a, ArmK<B>& o) {
    o = {f(a.l1), f(a.l2), f(a.m11_0), f(a.m22), f(a.h0), f(a.g1), f(a.g2), f(a.b1), f(a.b2)};
  };
  arm(in.arm, out.arm);
  out.wpos = f(in.wpos); out.kw = f(in.kw); out.bw = f(in.bw); out.mu = f(in.mu);
  out.inv_slip = f(in.inv_slip);
  for (int a = 0; a < 2; ++a) out.mx0[a] = f(in.mx0[a]);
  for (int i = 0; i < L.n; ++i) {
    for (int j = 0; j < L.n; ++j) out.A[i][j] = f(in.A[i][j]);
    for (int j = 0; j < L.m; ++j) out.B[i][j] = f(in.B[i][j]);
    out.C[i] = f(in.C[i]);
  }
  for (int j = 0; j < L.m; ++j) out.D[j] = f(in.D[j]);
  out.ct = in.ct;
  if (in.ct) arm(in.model, out.model);
  out.friction = in.friction;
  for (int r = 0; r < L.d(); ++r) out.y0[r] = f(in.y0[r]);
  out.cx = f(in.cx); out.cy = f(in.cy); out.radius = f(in.radius); out.omega = f(in.omega);
  for (int s = 0; s < 3; ++s) {
    out.sched[s].kind = in.sched[s].kind;
    out.sched[s].same_axes = in.sched[s].same_axes;
    out.sched[s].sin_from = in.sched[s].sin_from;
    for (int i = 0; i < 4; ++i)
      for (int a = 0; a < 2; ++a) out.sched[s].p[i][a] = f(in.sched[s].p[i][a]);
  }
}

// A spline through map_member's `f`, for a scalar member.
template <class A, class B, class F> void map_spline(const Spline<A>& in, Spline<B>& out, F f) {
  out.times.resize(in.times.size());
  for (size_t k = 0; k < in.times.size(); ++k) out.times[k] = f(in.times[k]);
  for (int a = 0; a < 2; ++a) {
    out.values[a].resize(in.values[a].size());
    out.curv[a].resize(in.curv[a].size());
    for (size_t k = 0; k < in.values[a].size(); ++k) {
      out.values[a][k] = f(in.values[a][k]);
      out.curv[a][k] = f(in.curv[a][k]);
    }
  }
}

// Lane l's number of a row of doubles (and of its tangent row, for a Dual).
template <class U> inline U read_one(const double* row, const double* drow, int offset) {
  if constexpr (std::is_same_v<U, double>) {
    return row[offset];
  } else {
    return {row[offset], drow[offset]};
  }
}

template <class T> inline T read_lanes(const double* const* rows, const double* const* drows, int offset) {
  if constexpr (std::is_same_v<T, double> || std::is_same_v<T, Dual<double>>) {
    return read_one<T>(rows[0], drows[0], offset);
  } else {
    T x;
    for (int l = 0; l < W; ++l) set_lane(x, l, read_one<LaneT<T>>(rows[l], drows[l], offset));
    return x;
  }
}

// Reads the members' rows (rows[l]: lane l's; drows their tangents).
template <class T> void read_member(const double* const* rows, const double* const* drows,
                                    const Layout& L, Member<T>& mb) {
  int offset = 0;
  auto next = [&]() { return read_lanes<T>(rows, drows, offset++); };
  auto arm = [&](ArmK<T>& a) {
    a.l1 = next(); a.l2 = next(); a.m11_0 = next(); a.m22 = next(); a.h0 = next();
    a.g1 = next(); a.g2 = next(); a.b1 = next(); a.b2 = next();
  };
  arm(mb.arm);
  mb.wpos = next(); mb.kw = next(); mb.bw = next(); mb.mu = next(); mb.inv_slip = next();
  mb.mx0[0] = next(); mb.mx0[1] = next();
  for (int i = 0; i < L.n; ++i)
    for (int j = 0; j < L.n; ++j) mb.A[i][j] = next();
  for (int i = 0; i < L.n; ++i)
    for (int j = 0; j < L.m; ++j) mb.B[i][j] = next();
  for (int i = 0; i < L.n; ++i) mb.C[i] = next();
  for (int j = 0; j < L.m; ++j) mb.D[j] = next();
  mb.ct = L.ct;
  if (L.ct) arm(mb.model);
  mb.friction = nonzero_anywhere(mb.mu);
  for (int r = 0; r < L.d(); ++r) mb.y0[r] = next();
  mb.cx = next(); mb.cy = next(); mb.radius = next();
  if (offset != L.omega_at()) std::abort();  // Layout::omega_at is out of step with this reader
  mb.omega = next();
  for (int s = 0; s < 3; ++s) {
    Sched<T>& sc = mb.sched[s];
    sc.kind = L.kind[s];
    for (int i = 0; i < 4; ++i)
      for (int a = 0; a < 2; ++a) sc.p[i][a] = constant<T>(0.0);
    if (sc.kind == kConstant) {
      for (int a = 0; a < 2; ++a) sc.p[0][a] = next();
    } else if (sc.kind == kSinusoid) {
      for (int i = 0; i < 4; ++i)
        for (int a = 0; a < 2; ++a) sc.p[i][a] = next();
      sc.same_axes = true;
      for (int i = 0; i < 4; ++i) sc.same_axes = sc.same_axes && identical(sc.p[i][0], sc.p[i][1]);
    } else {
      const int K = L.knots[s];
      for (int l = 0; l < Tr<T>::lanes; ++l) {
        Spline<LaneT<T>>& sp = sc.lane[l];
        int o = offset;
        auto at = [&](int j) { return read_one<LaneT<T>>(rows[l], drows[l], j); };
        sp.times.resize(K);
        for (int k = 0; k < K; ++k) sp.times[k] = at(o++);
        for (int a = 0; a < 2; ++a) {
          sp.values[a].resize(K);
          for (int k = 0; k < K; ++k) sp.values[a][k] = at(o++);
        }
        for (int a = 0; a < 2; ++a) {
          sp.curv[a].resize(K);
          for (int k = 0; k < K; ++k) sp.curv[a][k] = at(o++);
        }
      }
      offset += 5 * K;
    }
  }
  for (int s = 0; s < 3; ++s) {
    Sched<T>& sc = mb.sched[s];
    if (sc.kind != kSinusoid || !sc.same_axes) continue;
    if (identical(sc.p[1][0], mb.omega) && identical(sc.p[3][0], constant<T>(0.0))) {
      sc.sin_from = 0;
      continue;
    }
    for (int r = 0; r < s && sc.sin_from < 0; ++r) {
      const Sched<T>& o = mb.sched[r];
      if (o.kind == kSinusoid && o.same_axes && identical(sc.p[1][0], o.p[1][0]) && identical(sc.p[3][0], o.p[3][0]))
        sc.sin_from = 1 + r;
    }
  }
}

// Lane l of a vector member, as a scalar one (for the split steps).
template <class T> void lane_member(const Member<T>& in, int l, const Layout& L, Member<LaneT<T>>& out) {
  if constexpr (Tr<T>::lanes == 1) {
    out = in;
  } else {
    map_member(in, out, L, [l](const T& x) { return lane(x, l); });
    for (int s = 0; s < 3; ++s) out.sched[s].lane[0] = in.sched[s].lane[l];
  }
}

// A scalar member's values alone, and its values with zero tangents.
inline void value_members(const Member<double>& in, const Layout&, Member<double>& values,
                          Member<double>& zeroed) {
  values = in;
  zeroed = in;
}
inline void value_members(const Member<Dual<double>>& in, const Layout& L, Member<double>& values,
                          Member<Dual<double>>& zeroed) {
  map_member(in, values, L, [](const Dual<double>& x) { return x.v; });
  map_member(in, zeroed, L, [](const Dual<double>& x) { return Dual<double>{x.v, 0.0}; });
  for (int s = 0; s < 3; ++s) {
    map_spline(in.sched[s].lane[0], values.sched[s].lane[0], [](const Dual<double>& x) { return x.v; });
    map_spline(in.sched[s].lane[0], zeroed.sched[s].lane[0],
               [](const Dual<double>& x) { return Dual<double>{x.v, 0.0}; });
  }
}

// ------------------------------------------------------------- time terms
//
// kernel.TERM_ROWS at one time: x_d, ẋ_d, ẍ_d of the circle (28), then
// M_d, 1/M_d, C_d and K_d on both axes. The time is a T: on the step grid
// it carries no tangent; where a split step starts at a located switch it
// carries the switch's.

template <class T> struct Terms { T xd[2], vd[2], ad[2], md[2], inv_md[2], cd[2], kd[2]; };

// _schedules.Sampled for one member: the natural cubic spline through the
// knots, held at its end values.
template <class U> U spline_at(const Spline<U>& sp, int a, U t) {
  const auto& ts = sp.times;
  const int K = static_cast<int>(ts.size());
  U tc = sel(t < ts[0], ts[0], sel(t > ts[K - 1], ts[K - 1], t));
  // searchsorted(side="right") - 1, kept within [0, K - 2].
  double v = val(val(tc));
  int lo = 0, hi = K;
  while (lo < hi) {
    int mid = (lo + hi) / 2;
    if (val(val(ts[mid])) <= v) lo = mid + 1; else hi = mid;
  }
  int i = lo - 1 < 0 ? 0 : (lo - 1 > K - 2 ? K - 2 : lo - 1);
  U t0 = ts[i], t1 = ts[i + 1];
  U h = t1 - t0;
  U A = t1 - tc, B = tc - t0;
  U y0 = sp.values[a][i], y1 = sp.values[a][i + 1], m0 = sp.curv[a][i], m1 = sp.curv[a][i + 1];
  return (m0 * (A * A * A) + m1 * (B * B * B)) / (6.0 * h) + (y0 / h - m0 * h / 6.0) * A +
         (y1 / h - m1 * h / 6.0) * B;
}

template <class T> T schedule(const Sched<T>& s, int a, T t) {
  if (s.kind == kConstant) return s.p[0][a];
  if (s.kind == kSinusoid) {
    T sn, cs;
    sin_cos(s.p[1][a] * t + s.p[3][a], sn, cs);
    return s.p[0][a] * sn + s.p[2][a];
  }
  if constexpr (Tr<T>::lanes == 1) {
    return spline_at(s.lane[0], a, t);
  } else {
    T out;
    for (int l = 0; l < W; ++l) set_lane(out, l, spline_at(s.lane[l], a, lane(t, l)));
    return out;
  }
}

// Written into `o`, not returned: a returned Terms assigned to one already
// there was copied by memcpy, three times a step (callgrind).
// `phase`, where not null: sin and cos of the circle's ω t, already known
// (the block's phase table in `chunk`).
template <class T> HOT void time_terms_into(const Member<T>& mb, T t, Terms<T>& o,
                                            const double* phase = nullptr) {
  T s, c;
  if (phase) sin_cos_known(mb.omega * t, phase[0], phase[1], s, c);
  else sin_cos(mb.omega * t, s, c);
  T rw = mb.radius * mb.omega;
  o.xd[0] = mb.cx + mb.radius * (-c);
  o.xd[1] = mb.cy + mb.radius * s;
  o.vd[0] = rw * s;
  o.vd[1] = rw * c;
  o.ad[0] = rw * mb.omega * c;
  o.ad[1] = -(rw * mb.omega * s);
  // A schedule that is the same on both axes (the paper's) is evaluated
  // once, and a sinusoid takes a sine already computed for the same
  // argument (Sched::sin_from; the paper's share the circle's): the same
  // operations on the same inputs, so the same result.
  T* outs[3] = {o.md, o.cd, o.kd};
  T sines[4];
  sines[0] = s;
  for (int i = 0; i < 3; ++i) {
    const Sched<T>& sc = mb.sched[i];
    if (sc.kind == kSinusoid && sc.same_axes) {
      T sn, cs;
      if (sc.sin_from >= 0) sn = sines[sc.sin_from]; else sin_cos(sc.p[1][0] * t + sc.p[3][0], sn, cs);
      sines[i + 1] = sn;
      outs[i][0] = outs[i][1] = sc.p[0][0] * sn + sc.p[2][0];
    } else {
      outs[i][0] = schedule(sc, 0, t);
      outs[i][1] = sc.same_axes ? outs[i][0] : schedule(sc, 1, t);
    }
  }
  o.inv_md[0] = 1.0 / o.md[0];
  o.inv_md[1] = mb.sched[0].same_axes ? o.inv_md[0] : 1.0 / o.md[1];
}

template <class T> HOT Terms<T> time_terms(const Member<T>& mb, T t) {
  Terms<T> o;
  time_terms_into(mb, t, o);
  return o;
}

// ---------------------------------------------------------- the closed loop

template <class T> struct Meas {
  T s12, c12, j12, j22, x[2], xdot[2], f[2], depth, push;
  MOf<T> contact;
};

// kernel._measure. `mode` per lane: -1 for the wall law, 0 out of contact,
// 1 in contact (the mode a step holds).
template <class T> HOT Meas<T> measure(const Member<T>& k, const Trig<T>& tr, T w1, T w2,
                                          SOf<T> mode) {
  Meas<T> o;
  o.s12 = tr.s1 * tr.c2 + tr.c1 * tr.s2;
  o.c12 = tr.c1 * tr.c2 - tr.s1 * tr.s2;
  T a12 = k.arm.l2 * o.c12, b12 = k.arm.l2 * o.s12;
  o.x[0] = k.arm.l1 * tr.c1 + a12;
  o.x[1] = k.arm.l1 * tr.s1 + b12;
  o.j12 = -b12;
  o.j22 = a12;
  o.xdot[0] = -o.x[1] * w1 + o.j12 * w2;
  o.xdot[1] = o.x[0] * w1 + o.j22 * w2;
  o.depth = o.x[0] - k.wpos;
  o.push = k.kw * o.depth + k.bw * o.xdot[0];
  MOf<T> law = (val(o.depth) > 0.0) & (val(o.push) > 0.0);
  o.contact = sel_mask(mode, law);
  T fn = sel(o.contact, o.push, constant<T>(0.0));
  o.f[0] = -fn;
  o.f[1] = k.friction ? -(k.mu * fn * tanh_(o.xdot[1] * k.inv_slip)) : constant<T>(0.0);
  return o;
}

template <class T, int N> inline T dot(const T* c, const T* v) {
  T total = constant<T>(0.0);
  for (int i = 0; i < N; ++i) total = total + c[i] * v[i];
  return total;
}

template <class T> struct Outputs { T x[2], xdot[2], f[2], F[2], tau[2]; };
template <class T> struct StageAux { T depth, xdot1, push; MOf<T> contact; };

// kernel._computed_torque: F = M̂_x a + Ĉ_x Ĵ q̇ + Ĝ_x - f with (4) solved for ẍ.
template <class T> void computed_torque(const ArmK<T>& km, const Terms<T>& tm, const Trig<T>& tr,
                                        const Meas<T>& me, T w1, T w2, T F[2]) {
  T a[2];
  for (int i = 0; i < 2; ++i)
    a[i] = tm.ad[i] + tm.inv_md[i] * (me.f[i] - tm.cd[i] * (me.xdot[i] - tm.vd[i]) -
                                      tm.kd[i] * (me.x[i] - tm.xd[i]));
  T a12 = km.l2 * me.c12, b12 = km.l2 * me.s12;
  T j11 = -km.l1 * tr.s1 - b12, j12 = -b12, j21 = km.l1 * tr.c1 + a12, j22 = a12;
  T w12sq = (w1 + w2) * (w1 + w2);
  T bias0 = -km.l1 * tr.c1 * w1 * w1 - a12 * w12sq;
  T bias1 = -km.l1 * tr.s1 * w1 * w1 - b12 * w12sq;
  T det_j = j11 * j22 - j12 * j21;
  T r0 = a[0] - bias0, r1 = a[1] - bias1;
  T v1 = (j22 * r0 - j12 * r1) / det_j, v2 = (j11 * r1 - j21 * r0) / det_j;
  T m12 = km.m22 + km.h0 * tr.c2;
  T m11 = km.m11_0 + 2.0 * km.h0 * tr.c2;
  T h = km.h0 * tr.s2;
  T t1 = m11 * v1 + m12 * v2 - h * w2 * (2.0 * w1 + w2) + km.g1 * tr.c1 + km.g2 * me.c12 + km.b1 * w1;
  T t2 = m12 * v1 + km.m22 * v2 + h * w1 * w1 + km.g2 * me.c12 + km.b2 * w2;
  T p1 = (j22 * t1 - j21 * t2) / det_j, p2 = (j11 * t2 - j12 * t1) / det_j;
  F[0] = p1 - me.f[0];
  F[1] = p2 - me.f[1];
}

// kernel._rhs: ẏ of the closed loop at y, with its outputs and the wall's
// (δ, δ̇, push, mode) for the switch search.
template <class T, int N> HOT void rhs(const Member<T>& k, const Layout& L, const Terms<T>& tm,
                                   const T* y, const Trig<T>& tr, SOf<T> mode, T* ydot,
                                   Outputs<T>* out, StageAux<T>* aux) {
  T w1 = y[2], w2 = y[3];
  Meas<T> me = measure(k, tr, w1, w2, mode);
  T F[2];
  if (!k.ct) {
    for (int a = 0; a < 2; ++a) {
      const T* z = y + 4 + a * N;
      T e = me.x[a] - tm.xd[a];
      T u[3];
      if (L.m == 2) {  // (16)
        u[0] = me.f[a] + tm.md[a] * tm.ad[a] - tm.cd[a] * (me.xdot[a] - tm.vd[a]) - tm.kd[a] * e;
        u[1] = tm.md[a] * me.xdot[a];
      } else {  // (17)
        u[0] = me.f[a] + tm.md[a] * tm.ad[a] - tm.kd[a] * e;
        u[1] = tm.cd[a] * e;
        u[2] = tm.md[a] * me.x[a];
      }
      T* zdot = ydot + 4 + a * N;
      // B u and D u summed from the first input on, as the loops of
      // kernel._dot do (a zero start adds nothing), unrolled for m = 2, 3.
      const bool three = L.m == 3;
      for (int i = 0; i < N; ++i) {
        T bu = k.B[i][0] * u[0] + k.B[i][1] * u[1];
        if (three) bu = bu + k.B[i][2] * u[2];
        zdot[i] = dot<T, N>(k.A[i], z) + bu;
      }
      T du = k.D[0] * u[0] + k.D[1] * u[1];
      if (three) du = du + k.D[2] * u[2];
      F[a] = k.mx0[a] * tm.inv_md[a] * (dot<T, N>(k.C, z) + du);
    }
  } else {
    computed_torque(k.model, tm, tr, me, w1, w2, F);
  }
  // Plant (1): M q̈ = Jᵀ(F + f) - C q̇ - G - B q̇, M inverted by Cramer's rule.
  T p1 = F[0] + me.f[0], p2 = F[1] + me.f[1];
  T t1 = -me.x[1] * p1 + me.x[0] * p2, t2 = me.j12 * p1 + me.j22 * p2;
  const ArmK<T>& ar = k.arm;
  T h = ar.h0 * tr.s2;
  T r1 = t1 + h * w2 * (2.0 * w1 + w2) - ar.g1 * tr.c1 - ar.g2 * me.c12 - ar.b1 * w1;
  T r2 = t2 - h * w1 * w1 - ar.g2 * me.c12 - ar.b2 * w2;
  T m12 = ar.m22 + ar.h0 * tr.c2;
  T m11 = ar.m11_0 + 2.0 * ar.h0 * tr.c2;
  T inv_det = 1.0 / (m11 * ar.m22 - m12 * m12);
  ydot[0] = w1;
  ydot[1] = w2;
  ydot[2] = (ar.m22 * r1 - m12 * r2) * inv_det;
  ydot[3] = (m11 * r2 - m12 * r1) * inv_det;
  if (out) {
    for (int a = 0; a < 2; ++a) {
      out->x[a] = me.x[a];
      out->xdot[a] = me.xdot[a];
      out->f[a] = me.f[a];
      out->F[a] = F[a];
    }
    out->tau[0] = -me.x[1] * F[0] + me.x[0] * F[1];
    out->tau[1] = me.j12 * F[0] + me.j22 * F[1];
  }
  if (aux) *aux = {me.depth, me.xdot[0], me.push, me.contact};
}

// ------------------------------------------------------------------- RK4

template <class T, int N> struct Step {
  T y_end[4 + 2 * NMAX];
  Trig<T> trig;
  T k[4][4 + 2 * NMAX];
  MOf<T> held;
  StageAux<T> st[4];
};

// kernel._rk4 (through _rk4_stages): one classic RK4 step over h in one
// contact mode, the first stage's unless `mode` fixes it; sin/cos of the
// stages by shifting those of y.
// The time terms at the step's start, middle and end.
template <class T, int N> void rk4(const Member<T>& k, const Layout& L, const Terms<T>& t0, const Terms<T>& t_mid,
                                   const Terms<T>& t1, const T* y, const Trig<T>& trig, T h, SOf<T> mode,
                                   Step<T, N>& s) {
  constexpr int d = 4 + 2 * N;
  T half = 0.5 * h;
  T v[d];
  s.trig = trig;
  rhs<T, N>(k, L, t0, y, trig, mode, s.k[0], nullptr, &s.st[0]);
  s.held = s.st[0].contact;
  SOf<T> held = sel(s.held, constant<SOf<T>>(1.0), constant<SOf<T>>(0.0));
  const T step_of[3] = {half, half, h};
  for (int i = 1; i < 4; ++i) {
    T c = step_of[i - 1];
    for (int r = 0; r < d; ++r) v[r] = y[r] + c * s.k[i - 1][r];
    Trig<T> ti = shift(trig, c * s.k[i - 1][0], c * s.k[i - 1][1]);
    rhs<T, N>(k, L, i == 3 ? t1 : t_mid, v, ti, held, s.k[i], nullptr, &s.st[i]);
  }
  T sixth = h / 6.0;
  for (int r = 0; r < d; ++r)
    s.y_end[r] = y[r] + sixth * (s.k[0][r] + 2.0 * s.k[1][r] + 2.0 * s.k[2][r] + s.k[3][r]);
}

// events.suspect: may the step in mode `held` have crossed g = 0?
template <class T> MOf<T> suspect(MOf<T> held, const StageAux<T>* st, T h) {
  using S = SOf<T>;
  using M = MOf<T>;
  M flip = mnot(held) & held;  // false
  for (int i = 1; i < 4; ++i) {
    M in = (val(st[i].depth) > 0.0) & (val(st[i].push) > 0.0);
    flip = flip | (in ^ held);
  }
  S hv = val(h);
  S d0 = val(st[0].depth), d3 = val(st[3].depth);
  S c1 = d0 + hv * val(st[0].xdot1) / 3.0, c2 = d3 - hv * val(st[3].xdot1) / 3.0;
  S lo = sel(d0 < d3, d0, d3), lo2 = sel(c1 < c2, c1, c2);
  lo = sel(lo < lo2, lo, lo2);
  S hi = sel(d0 > d3, d0, d3), hi2 = sel(c1 > c2, c1, c2);
  hi = sel(hi > hi2, hi, hi2);
  M graze = sel_m(held, lo <= 0.0, (hi > 0.0) & (d0 <= 0.0));
  return flip | graze;
}

// --------------------------------------------------- contact switches
//
// events.py's search and split, for one member (T is double or
// Dual<double>). PROBES, REFINE and MAX_SWITCHES are events.py's.

constexpr int PROBES = 8, REFINE = 6, MAX_SWITCHES = 2;

// events.dense_weights: RK4's continuous extension of order 3.
template <class U> inline void dense_weights(U th, U b[4]) {
  U t2 = th * th, t3 = th * th * th;
  b[0] = th - 1.5 * t2 + (2.0 / 3.0) * t3;
  b[1] = t2 - (2.0 / 3.0) * t3;
  b[2] = b[1];
  b[3] = -0.5 * t2 + (2.0 / 3.0) * t3;
}

// kernel._probe: (δ, push) at θ along the step, from its stages.
template <class T, int N, class U> void probe(const Member<T>& k, const T* y, const Step<T, N>& s, T h,
                                              U th, T& depth, T& push) {
  U b[4];
  dense_weights(th, b);
  T dy[4];
  for (int r = 0; r < 4; ++r) {
    T acc = b[0] * s.k[0][r];
    for (int i = 1; i < 4; ++i) acc = acc + b[i] * s.k[i][r];
    dy[r] = h * acc;
  }
  Trig<T> tt = shift(s.trig, dy[0], dy[1]);
  Meas<T> me = measure(k, tt, y[2] + dy[2], y[3] + dy[3], -1.0);
  depth = me.depth;
  push = me.push;
}

inline double secant(double ta, double ga, double tb, double gb) {
  double denom = gb - ga;
  bool flat = denom == 0;
  double th = ta - ga * (tb - ta) / (flat ? 1.0 : denom);
  double x = flat ? 0.5 * (ta + tb) : th;
  x = x < ta ? ta : x;  // jnp.clip: max with the lower end, then min with the upper
  return x > tb ? tb : x;
}

template <class T> inline double gmin(T depth, T push) {
  double a = val(depth), b = val(push);
  return a < b ? a : b;
}

// events._bracket_and_refine on the values: (θ, found).
template <class T, int N> void bracket_and_refine(const Member<double>& kv, const double* yv,
                                                  const Step<double, N>& sv, double h, bool mode,
                                                  double g0, double& theta, bool& found) {
  double ta = 0, ga = g0, tb = 1, gb = g0, prev_t = 0, prev_g = g0, last = 0;
  found = false;
  for (int j = 0; j < PROBES + REFINE; ++j) {
    bool on_grid = j < PROBES;
    double th = on_grid ? 1.0 * (j + 1) / PROBES : secant(ta, ga, tb, gb);
    double depth, push;
    probe<double, N, double>(kv, yv, sv, h, th, depth, push);
    double g = depth < push ? depth : push;
    bool same = ((depth > 0) && (push > 0)) == mode;
    bool take = on_grid && !same && !found && ((prev_g > 0) == mode);
    bool refine = !on_grid && found;
    bool to_a = refine && same, to_b = refine && !same;
    double ga_new = take ? prev_g : (to_a ? g : ga);
    double gb_new = (take || to_b) ? g : gb;
    ta = take ? prev_t : (to_a ? th : ta);
    ga = (to_b && last < 0) ? 0.5 * ga_new : ga_new;
    tb = (take || to_b) ? th : tb;
    gb = (to_a && last > 0) ? 0.5 * gb_new : gb_new;
    found = found || take;
    prev_t = th;
    prev_g = g;
    last = to_a ? 1.0 : (to_b ? -1.0 : last);
  }
  theta = found ? secant(ta, ga, tb, gb) : 1.0;
}

// The values of a scalar Step (for the search).

template <int N> inline const Step<double, N>& step_values(const Step<double, N>& s, Step<double, N>&) {
  return s;
}
template <int N> const Step<double, N>& step_values(const Step<Dual<double>, N>& s, Step<double, N>& out) {
  out.trig = {s.trig.s1.v, s.trig.c1.v, s.trig.s2.v, s.trig.c2.v};
  for (int i = 0; i < 4; ++i)
    for (int r = 0; r < 4 + 2 * N; ++r) out.k[i][r] = s.k[i][r].v;
  return out;
}

// The same with zero tangents (∂g/∂θ alone).
template <int N> void zero_tangents(const Step<Dual<double>, N>& s, Step<Dual<double>, N>& out) {
  auto z = [](Dual<double> x) { return Dual<double>{x.v, 0.0}; };
  out.trig = {z(s.trig.s1), z(s.trig.c1), z(s.trig.s2), z(s.trig.c2)};
  for (int i = 0; i < 4; ++i)
    for (int r = 0; r < 4 + 2 * N; ++r) out.k[i][r] = z(s.k[i][r]);
}

// events.locate: θ of the first switch, with its implicit derivative
// dθ = -(∂g/∂args · d args) / (∂g/∂θ) for a Dual.
template <class T, int N> T locate(const Member<T>& k, const Member<double>& kv, const Member<T>& kz,
                                   const T* y, const Step<T, N>& s, T h, bool mode, double g0,
                                   bool& found) {
  double yv[4 + 2 * NMAX];
  for (int r = 0; r < 4 + 2 * N; ++r) yv[r] = val(y[r]);
  Step<double, N> sv_store;
  const Step<double, N>& sv = step_values(s, sv_store);
  double theta;
  bracket_and_refine<T, N>(kv, yv, sv, val(h), mode, g0, theta, found);
  if constexpr (std::is_same_v<T, double>) {
    return theta;
  } else {
    T depth, push;
    probe<T, N, double>(k, y, s, h, theta, depth, push);
    double dg_args = depth.v < push.v ? depth.d : push.d;
    Step<T, N> sz;
    zero_tangents(s, sz);
    T yz[4 + 2 * NMAX];
    for (int r = 0; r < 4 + 2 * N; ++r) yz[r] = {y[r].v, 0.0};
    T hz = {h.v, 0.0};
    probe<T, N, T>(kz, yz, sz, hz, T{theta, 1.0}, depth, push);
    double dg_theta = depth.v < push.v ? depth.d : push.d;
    bool ok = found && dg_theta != 0;
    return {theta, ok ? -dg_args / dg_theta : 0.0};
  }
}

// kernel.split_step through events.resolve: one step of dt from y at the
// grid time t, split at each contact switch it crosses.
template <class T, int N> void split_step(const Member<T>& k, const Member<double>& kv,
                                          const Member<T>& kz, const Layout& L, T* y, double t,
                                          double dt) {
  constexpr int d = 4 + 2 * N;
  T tt = constant<T>(t), h_rest = constant<T>(dt), h_to = constant<T>(0.0);
  double mode = -1;
  bool trial = true;
  int left = MAX_SWITCHES;
  Step<T, N> s;
  for (int pass = 0; pass < 2 * MAX_SWITCHES + 1; ++pass) {
    if (trial && !(val(h_rest) > 0)) continue;  // idle: this member's step is done
    T h_now = trial ? h_rest : h_to;
    Terms<T> tm[3] = {time_terms(k, tt), time_terms(k, tt + 0.5 * h_now), time_terms(k, tt + h_now)};
    rk4<T, N>(k, L, tm[0], tm[1], tm[2], y, sincos_of(y[0], y[1]), h_now, mode, s);
    bool held = s.held;
    bool need = trial && left > 0 && suspect<T>(s.held, s.st, h_now);
    T theta = constant<T>(1.0);
    bool found = false;
    if (need) {
      double g0 = gmin(s.st[0].depth, s.st[0].push);
      theta = locate<T, N>(k, kv, kz, y, s, h_now, held, g0, found);
      found = found && need;
    }
    bool advance = !(trial && found);
    if (advance) {
      for (int r = 0; r < d; ++r) y[r] = s.y_end[r];
      tt = tt + h_now;
      h_rest = h_rest - h_now;
    }
    if (trial && found) h_to = theta * h_rest;
    mode = trial ? (held ? 1.0 : 0.0) : (held ? 0.0 : 1.0);
    if (!trial) left -= 1;
    trial = advance;
  }
}

// -------------------------------------------------------------- a chunk

// loop.healthy: finite, and every joint rate below the limit.
template <class T, int N> MOf<T> healthy(const T* y, double limit) {
  constexpr int lanes = Tr<T>::lanes;
  bool ok[W];
  for (int l = 0; l < W; ++l) ok[l] = true;
  for (int r = 0; r < 4 + 2 * N; ++r) {
    for (int l = 0; l < lanes; ++l) {
      double x;
      if constexpr (lanes == 1) x = val(y[r]); else x = val(y[r])[l];
      ok[l] = ok[l] && std::isfinite(x) && (r < 2 || r > 3 || std::fabs(x) < limit);
    }
  }
  return mask_of<MOf<T>>(ok);
}

// The Trajectory's fields (loop.Trajectory, in its order): t, then q, q̇,
// x, ẋ, x_d, ẋ_d, e, f, F, τ (two per sample each) and z (2n), each one
// result buffer of its own, so that a rollout's outputs reach the user as
// they are written (slicing them out of one array of records copied them
// all again: 8 ms of a 70 ms batch of 256 members).
constexpr int N_FIELDS = 11;  // q to z: the fields with a tangent
struct Out {
  long n_rec;                 // samples per member
  int width[N_FIELDS];        // doubles per sample: 2, and 2n for z
  double* t;                  // (B, n_rec) [s]
  double* field[N_FIELDS];    // (B, n_rec, width)
  double* dfield[N_FIELDS];   // their tangents, or null
  double* bad;                // (B,): 1.0 for a diverged member
};

// Lane l of the w values at `src` into sample `at` of a field (and its
// tangent), NaN and 0 where the member has diverged.
template <class T, int w> HOT void write_lane(const T* src, int l, bool bad, long at, double* field,
                                              double* dfield) {
  double* dst = field + at * w;
  for (int r = 0; r < w; ++r) {
    LaneT<T> x;
    if constexpr (Tr<T>::lanes == 1) x = src[r]; else x = lane(src[r], l);
    if constexpr (IsDual<T>::value) {
      dst[r] = bad ? NAN : x.v;
      dfield[at * w + r] = bad ? 0.0 : x.d;
    } else {
      dst[r] = bad ? NAN : x;
    }
  }
}

// Writes sample i of each lane's member (fast.integrate's `sample`); NaN
// (tangent 0) where the member has diverged. member[l] < 0: a spare lane.
template <class T, int N> void record(const Member<T>& k, const Layout& L, const T* y, long i,
                                      const bool* bad, const long* member, const Out& o) {
  constexpr int d = 4 + 2 * N;
  const double t = static_cast<double>(i * L.stride) * L.dt;
  Terms<T> tm = time_terms(k, constant<T>(t));
  T ydot[d];
  Outputs<T> out;
  rhs<T, N>(k, L, tm, y, sincos_of(y[0], y[1]), constant<SOf<T>>(-1.0), ydot, &out, nullptr);
  T e[2] = {out.x[0] - tm.xd[0], out.x[1] - tm.xd[1]};
  const T* src[N_FIELDS] = {y, y + 2, out.x, out.xdot, tm.xd, tm.vd, e, out.f, out.F, out.tau, y + 4};
  for (int l = 0; l < Tr<T>::lanes; ++l) {
    if (member[l] < 0) continue;
    const long at = member[l] * o.n_rec + i;
    o.t[at] = t;
    for (int f = 0; f < N_FIELDS; ++f) {
      if (f == N_FIELDS - 1) write_lane<T, 2 * N>(src[f], l, bad[l], at, o.field[f], o.dfield[f]);
      else write_lane<T, 2>(src[f], l, bad[l], at, o.field[f], o.dfield[f]);
    }
  }
}

// Rolls out members [b0, b0 + lanes) of the batch's `count` (lanes past it
// repeat the last member and are not written): fast.integrate, member by
// member.
// `horizon_phase`: the circle's phase at every half step of the horizon
// (phase_table from t = 0), where the whole batch shares ω; else null.
template <class T, int N> void chunk(const Layout& L, const double* P, const double* dP, long b0,
                                     long count, const double* horizon_phase, const Out& o) {
  constexpr int d = 4 + 2 * N;
  constexpr int lanes = Tr<T>::lanes;
  using U = LaneT<T>;
  const double* rows[W];
  const double* drows[W];
  long member[W];
  for (int l = 0; l < lanes; ++l) {
    member[l] = b0 + l < count ? b0 + l : count - 1;
    rows[l] = P + member[l] * L.p;
    drows[l] = dP ? dP + member[l] * L.p : nullptr;
  }
  Member<T> k;
  read_member(rows, drows, L, k);
  long written[W];  // the member each lane writes, -1 for the spare lanes
  for (int l = 0; l < lanes; ++l) written[l] = b0 + l < count ? member[l] : -1;
  const double dt = L.dt;
  const double limit = std::fmin(1e3, 0.1 / dt);  // loop.MAX_JOINT_RATE, kernel.MAX_STEP_ANGLE
  T y[d], y_new[d];
  for (int r = 0; r < d; ++r) y[r] = k.y0[r];
  bool bad[W] = {}, none[W] = {};
  {
    MOf<T> ok = healthy<T, N>(y, limit);
    for (int l = 0; l < lanes; ++l) bad[l] = !lane_true(ok, l);
  }
  // The members one at a time, built when a split step first needs them:
  // as they are, by value alone (the search), and with zero tangents (∂g/∂θ).
  Member<U> ks[W], kz[W];
  Member<double> kv[W];
  bool built[W] = {};
  Step<T, N> st;
  Terms<T> tm[3];  // the step's start, middle and end; start and end swap roles
  // The circle's phase at the block's half steps: the batch's table, or
  // where every lane has the same ω, one table per block instead of a
  // sin/cos at every stage time.
  double omega;
  const bool own = !horizon_phase && uniform(k.omega, omega);
  std::vector<double> phase(own ? 2 * (2 * L.stride + 1) : 0);
  const double* block_phase = nullptr;
  auto at = [&](long h) { return block_phase ? block_phase + 2 * h : nullptr; };
  for (long i = 0; i < L.n_blocks; ++i) {
    const double base = static_cast<double>(i * L.stride);
    record<T, N>(k, L, y, i, bad, written, o);
    bool all_bad = true;
    for (int l = 0; l < lanes; ++l) all_bad = all_bad && bad[l];
    if (all_bad) continue;  // held, and recorded as NaN from here on
    for (int r = 0; r < d; ++r) y_new[r] = y[r];
    MOf<T> susp = mask_of<MOf<T>>(none);
    Terms<T>* t_start = &tm[0];
    Terms<T>* t_end = &tm[2];
    if (own) {
      phase_table(omega, base, L.stride, dt, phase.data());
      block_phase = phase.data();
    } else if (horizon_phase) {
      block_phase = horizon_phase + 2 * (2 * i * L.stride);
    }
    time_terms_into(k, constant<T>(base * dt), *t_start, at(0));
    for (long j = 0; j < L.stride; ++j) {
      time_terms_into(k, constant<T>((base + (j + 0.5)) * dt), tm[1], at(2 * j + 1));
      time_terms_into(k, constant<T>((base + (j + 1)) * dt), *t_end, at(2 * j + 2));
      rk4<T, N>(k, L, *t_start, tm[1], *t_end, y_new, sincos_of(y_new[0], y_new[1]), constant<T>(dt),
                constant<SOf<T>>(-1.0), st);
      susp = susp | suspect<T>(st.held, st.st, constant<T>(dt));
      for (int r = 0; r < d; ++r) y_new[r] = st.y_end[r];
      std::swap(t_start, t_end);
    }
    // A member whose block may have crossed a switch redoes it on its own,
    // each step split at its switches (fast.integrate's redone block).
    for (int l = 0; l < lanes; ++l) {
      // Lanes past the batch repeat its last member: not redone, not written.
      if (!lane_true(susp, l) || bad[l] || written[l] < 0) continue;
      if (!built[l]) {
        lane_member(k, l, L, ks[l]);
        value_members(ks[l], L, kv[l], kz[l]);
        built[l] = true;
      }
      U yl[d];
      for (int r = 0; r < d; ++r) {
        if constexpr (lanes == 1) yl[r] = y[r]; else yl[r] = lane(y[r], l);
      }
      for (long j = 0; j < L.stride; ++j)
        split_step<U, N>(ks[l], kv[l], kz[l], L, yl, static_cast<double>(i * L.stride + j) * dt, dt);
      for (int r = 0; r < d; ++r) {
        if constexpr (lanes == 1) y_new[r] = yl[r]; else set_lane(y_new[r], l, yl[r]);
      }
    }
    // The last healthy state is held (fast.integrate).
    MOf<T> ok = healthy<T, N>(y_new, limit);
    for (int l = 0; l < lanes; ++l) bad[l] = bad[l] || !lane_true(ok, l);
    MOf<T> keep = mask_of<MOf<T>>(bad);
    for (int r = 0; r < d; ++r) y[r] = sel(keep, y[r], y_new[r]);
  }
  record<T, N>(k, L, y, L.n_blocks, bad, written, o);
  for (int l = 0; l < lanes; ++l)
    if (written[l] >= 0) o.bad[written[l]] = bad[l] ? 1.0 : 0.0;
}

// The whole batch in vectors of W members. The last vector, if the batch
// does not fill it, repeats the last member in its spare lanes: a vector
// costs about what one member alone does, so only a single member left
// over runs in scalar form.
//
// Where every member has the same ω (by value) and the batch spans more
// than one vector, the circle's phase is tabled once for the horizon
// (16 bytes a half step: 5 MB for 16 s at dt = 1e-4, at most kMaxPhase),
// instead of once per block in each vector.
constexpr long kMaxPhase = long{1} << 20;  // half steps: 16 MiB
template <int N> void batch(const Layout& L, const double* P, const double* dP, long count, const Out& o) {
  const long half_steps = 2 * L.n_blocks * L.stride + 1;
  bool shared = count > W && half_steps <= kMaxPhase;
  const double omega = count > 0 ? P[L.omega_at()] : 0.0;
  for (long b = 1; b < count && shared; ++b) shared = P[b * L.p + L.omega_at()] == omega;
  std::vector<double> phase(shared ? 2 * half_steps : 0);
  if (shared) phase_table(omega, 0.0, L.n_blocks * L.stride, L.dt, phase.data());
  const double* table = shared ? phase.data() : nullptr;
  for (long b = 0; b < count; b += W) {
    if (count - b == 1) {
      if (dP) chunk<Dual<double>, N>(L, P, dP, b, count, table, o);
      else chunk<double, N>(L, P, dP, b, count, table, o);
    } else if (dP) {
      chunk<Dual<v4>, N>(L, P, dP, b, count, table, o);
    } else {
      chunk<v4, N>(L, P, dP, b, count, table, o);
    }
  }
}

// Asks the kernel to back the 2 MiB-aligned part of a result buffer with
// huge pages, as NumPy does for its arrays of 4 MiB or more: the
// buffers come fresh from XLA at each call, and faulting them in by 4 KiB
// pages took 17 ms per 49 MB here, against 3.5 ms by huge pages. Only where
// the pages are first touched does it change anything, and it changes no
// value; where it is refused (no transparent huge pages), nothing happens.
void prefer_huge_pages(double* data, size_t count) {
#if defined(__linux__) && defined(MADV_HUGEPAGE)
  constexpr uintptr_t kHuge = uintptr_t{2} << 20;
  const size_t bytes = count * sizeof(double);
  const uintptr_t begin = (reinterpret_cast<uintptr_t>(data) + kHuge - 1) & ~(kHuge - 1);
  const uintptr_t end = (reinterpret_cast<uintptr_t>(data) + bytes) & ~(kHuge - 1);
  if (end > begin) madvise(reinterpret_cast<void*>(begin), end - begin, MADV_HUGEPAGE);
#else
  (void)data;
  (void)count;
#endif
}

// The results' buffers: t, the N_FIELDS fields, their tangents if `tangents`,
// then `bad`; checked against the shapes the layout gives.
ffi::Error outputs(const ffi::RemainingRets& rets, const Layout& L, long count, bool tangents, Out& o) {
  const size_t n_out = 2 + N_FIELDS * (tangents ? 2 : 1);
  if (rets.size() != n_out) return ffi::Error::InvalidArgument("udejax native rollout: wrong number of results");
  o.n_rec = L.n_blocks + 1;
  for (int f = 0; f < N_FIELDS; ++f) o.width[f] = f == N_FIELDS - 1 ? 2 * L.n : 2;
  auto buffer = [&](size_t i, size_t size, double*& ptr) -> bool {
    auto r = rets.get<ffi::Buffer<ffi::F64>>(i);
    if (!r.has_value() || (*r)->element_count() != size) return false;
    ptr = (*r)->typed_data();
    prefer_huge_pages(ptr, size);
    return true;
  };
  bool ok = buffer(0, count * o.n_rec, o.t) && buffer(n_out - 1, count, o.bad);
  for (int f = 0; f < N_FIELDS; ++f) {
    const size_t size = count * o.n_rec * o.width[f];
    ok = ok && buffer(1 + f, size, o.field[f]);
    o.dfield[f] = nullptr;
    if (tangents) ok = ok && buffer(1 + N_FIELDS + f, size, o.dfield[f]);
  }
  return ok ? ffi::Error::Success()
            : ffi::Error::InvalidArgument("udejax native rollout: output shapes do not match");
}

ffi::Error run(ffi::Buffer<ffi::F64> P, const double* dP, ffi::Span<const int64_t> layout, double dt,
               const ffi::RemainingRets& rets) {
  if (layout.size() != 12) return ffi::Error::InvalidArgument("udejax native rollout: layout needs 12 entries");
  Layout L;
  L.n = static_cast<int>(layout[0]);
  L.m = static_cast<int>(layout[1]);
  L.ct = layout[2] != 0;
  for (int s = 0; s < 3; ++s) {
    L.kind[s] = static_cast<int>(layout[3 + 2 * s]);
    L.knots[s] = static_cast<int>(layout[4 + 2 * s]);
  }
  L.n_blocks = layout[9];
  L.stride = layout[10];
  L.p = static_cast<int>(layout[11]);
  L.dt = dt;
  auto dims = P.dimensions();
  if (dims.size() < 1 || dims.back() != L.p || L.p != L.expected_p())
    return ffi::Error::InvalidArgument("udejax native rollout: the input rows do not match the layout");
  if (L.n < 0 || L.n > NMAX || (L.m != 2 && L.m != 3))
    return ffi::Error::InvalidArgument("udejax native rollout: unsupported controller size");
  for (int s = 0; s < 3; ++s)
    if (L.kind[s] < kConstant || L.kind[s] > kSpline || (L.kind[s] == kSpline && L.knots[s] < 2))
      return ffi::Error::InvalidArgument("udejax native rollout: unsupported schedule");
  const long count = static_cast<long>(P.element_count() / L.p);
  Out o;
  if (ffi::Error err = outputs(rets, L, count, dP != nullptr, o); err.failure()) return err;
  const double* p = P.typed_data();
  switch (L.n) {
    case 0: batch<0>(L, p, dP, count, o); break;
    case 1: batch<1>(L, p, dP, count, o); break;
    case 2: batch<2>(L, p, dP, count, o); break;
    case 3: batch<3>(L, p, dP, count, o); break;
    case 4: batch<4>(L, p, dP, count, o); break;
    case 5: batch<5>(L, p, dP, count, o); break;
    case 6: batch<6>(L, p, dP, count, o); break;
  }
  return ffi::Error::Success();
}

// Results: t, the fields (q to z), bad.
ffi::Error Rollout(ffi::Buffer<ffi::F64> P, ffi::RemainingRets rets, ffi::Span<const int64_t> layout, double dt) {
  return run(P, nullptr, layout, dt, rets);
}

// Results: t, the fields, their tangents along the rows' tangents dP, bad.
ffi::Error RolloutJvp(ffi::Buffer<ffi::F64> P, ffi::Buffer<ffi::F64> dP, ffi::RemainingRets rets,
                      ffi::Span<const int64_t> layout, double dt) {
  if (dP.element_count() != P.element_count())
    return ffi::Error::InvalidArgument("udejax native rollout: the tangent rows do not match the inputs");
  return run(P, dP.typed_data(), layout, dt, rets);
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(udejax_rollout, Rollout,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::Buffer<ffi::F64>>()
                                  .RemainingRets()
                                  .Attr<ffi::Span<const int64_t>>("layout")
                                  .Attr<double>("dt"));

XLA_FFI_DEFINE_HANDLER_SYMBOL(udejax_rollout_jvp, RolloutJvp,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::Buffer<ffi::F64>>()
                                  .Arg<ffi::Buffer<ffi::F64>>()
                                  .RemainingRets()
                                  .Attr<ffi::Span<const int64_t>>("layout")
                                  .Attr<double>("dt"));

// The layout's version: native.py checks it against its own.
extern "C" int udejax_native_version() { return 2; }
// Members per vector, as built (native.py's batch limit depends on it).
extern "C" int udejax_native_lanes() { return W; }
