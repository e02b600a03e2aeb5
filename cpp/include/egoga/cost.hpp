#pragma once
/// The per-candidate cost (paper eq. 8-10, Algorithm 3) on the bird's-eye view, shared by host
/// and device: the CPU loop and the CUDA kernel call exactly these functions.
///
/// Reference cell (r, c) of BEV k sits at vehicle-frame point p = (x(r), y(c)). A candidate motion
/// M = (dx, dy, dtheta) is the pose of frame k+1 in frame k, so that point has coordinates
/// q = R(dtheta)^T (p - t) in frame k+1 (eq. 9 written as a pull: we sample BEV k+1 at q instead
/// of pushing its pixels, which leaves no holes). The cost is the mean of squared intensity
/// differences over the cells where both samples are valid (eq. 10 over the valid overlap).
///
/// Squared differences are accumulated as integers in units of 1/256 grey level^2, so a sum does
/// not depend on the order in which threads add it: CPU and GPU costs are bit-identical.

#include <cmath>
#include <cstdint>

#include "egoga/hd.hpp"
#include "egoga/types.hpp"

namespace egoga {

/// Geometry of a BEV grid: row r runs along x (forward) from x_max down, column c along y (left)
/// from y_max down; cell centres x(r) = x_max - (r + 0.5) res, y(c) = y_max - (c + 0.5) res.
struct BevGrid {
  int rows = 0;
  int cols = 0;
  float res = 0.0f;    ///< metres per cell
  float x_max = 0.0f;  ///< forward edge of the grid [m]
  float y_max = 0.0f;  ///< left edge of the grid [m]
  double inv_res = 0.0;  ///< 1 / res, computed once on the host (no division per candidate)
  /// Camera height [m] for the plane genes (Motion::pitch, dpitch, roll, droll); 0 ignores them (a
  /// camera looking down at a floor, where the image itself is the BEV).
  float plane_h = 0.0f;
};

/// Fixed-point scale of accumulated squared differences (1/256 grey level^2).
constexpr float kCostScale = 256.0f;

/// Integer accumulator of one candidate's cost.
struct CostAccum {
  std::uint64_t sse = 0;    ///< sum of squared differences, in 1/kCostScale units
  std::uint32_t count = 0;  ///< number of cells in the valid overlap
};

/// sin and cos of a double angle from plain arithmetic (range reduction + Taylor series to x^27,
/// error < 3e-15 on [-pi, pi]); used instead of libm so that host and device agree exactly.
EGOGA_HD void portable_sincos(double a, double* s, double* c) {
  const double kTwoPi = 6.283185307179586476925286766559;
  const double kInvTwoPi = 0.159154943091895335768883763373;
  const double kPi = 3.141592653589793238462643383280;
  // Reduce to [-pi, pi] (exact enough for the small angles a GA produces; any angle is accepted).
  double k = a * kInvTwoPi;
  k = (k >= 0.0) ? static_cast<double>(static_cast<long long>(k + 0.5))
                 : -static_cast<double>(static_cast<long long>(-k + 0.5));
  double x = a - k * kTwoPi;
  if (x > kPi) x -= kTwoPi;
  if (x < -kPi) x += kTwoPi;
  const double x2 = x * x;
  // Horner form: sin = x (1 - x2/(2*3) (1 - x2/(4*5) (...))), cos = 1 - x2/(1*2) (1 - ...). The
  // reciprocals are exact compile-time constants once unrolled; host and device round alike.
  double sn = 1.0;
  double cs = 1.0;
#if defined(__CUDACC__)
#pragma unroll
#endif
  for (int n = 13; n >= 1; --n) {
    const double inv_s = 1.0 / static_cast<double>((2 * n) * (2 * n + 1));
    const double inv_c = 1.0 / static_cast<double>((2 * n - 1) * (2 * n));
    sn = 1.0 - (x2 * inv_s) * sn;
    cs = 1.0 - (x2 * inv_c) * cs;
  }
  *s = x * sn;
  *c = cs;
}

/// Largest |angle| [rad] a candidate's angle genes may hold (see warp_coeffs).
constexpr float kMaxAngle = 1.0e6f;

/// True for a finite angle with |a| < kMaxAngle (false for NaN).
EGOGA_HD bool angle_in_range(float a) { return a > -kMaxAngle && a < kMaxAngle; }

/// Per-candidate warp: the fractional source cell (r', c') in BEV k+1 of reference cell (r, c) is
/// the plane homography r' = (h0 r + h1 c + h2) / d, c' = (h3 r + h4 c + h5) / d with
/// d = h6 r + h7 c + 1 (eq. 9 in BEV cells; h6 = h7 = 0 and a rotation block for a pure planar motion).
struct WarpCoeffs {
  float h[8] = {1.0f, 0.0f, 0.0f, 0.0f, 1.0f, 0.0f, 0.0f, 0.0f};
};

/// 3x3 matrix product c = a * b (row-major, double).
EGOGA_HD void mat3_mul(const double* a, const double* b, double* c) {
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) {
      double v = 0.0;
      for (int k = 0; k < 3; ++k) v += a[3 * i + k] * b[3 * k + j];
      c[3 * i + j] = v;
    }
}

/// Rx(roll) * Ry(pitch) (vehicle frame: pitch about y, positive tilts x down; roll about x,
/// positive lifts the left side), from portable sin/cos.
EGOGA_HD void attitude_matrix(double roll, double pitch, double* R) {
  double sr, cr, sp, cp;
  portable_sincos(roll, &sr, &cr);
  portable_sincos(pitch, &sp, &cp);
  R[0] = cp;       R[1] = 0.0; R[2] = sp;
  R[3] = sr * sp;  R[4] = cr;  R[5] = -sr * cp;
  R[6] = -cr * sp; R[7] = sr;  R[8] = cr * cp;
}

/// Eq. 9: warp of candidate m on grid g (composed in double, rounded once to float).
///
/// Reference cell u = (r, c, 1) sits at nominal point p' = (x(r), y(c)) of BEV k. With the plane
/// genes (grid.plane_h > 0) the chain is: the ray from the camera C = (0, 0, h) through p' turned by
/// frame k's attitude error A1 = Rx(roll) Ry(pitch) meets the road at the true point p; the motion
/// gives q = R(dtheta)^T (p - t) in frame k+1; the ray from C to q, seen with frame k+1's attitude
/// error A2 = Rx(roll + droll) Ry(pitch + dpitch), met the road at q' in frame k+1's nominal BEV. Every step
/// is projective, so (r', c') = H u with H = Cinv D A2^T E M D A1 B:
///   B u = p' - C (the ray), D = diag(1, 1, -1/h) (ray -> road point), E = diag(1, 1, -h)
///   (road point -> ray), M the planar motion, Cinv metres -> cells. Without plane genes
///   D E = I and D B = the cell -> metre map, so H is the rigid motion of the paper's eq. 9.
EGOGA_HD WarpCoeffs warp_coeffs(const BevGrid& g, const Motion& m) {
  // An angle gene this large (or not a number) has no accurate reduction to [-pi, pi], and beyond
  // ~6e19 rad portable_sincos's integer step is undefined: such a candidate maps every cell to row -1,
  // a miss everywhere (cost_range counts no sample), rather than to an arbitrary angle.
  if (!(angle_in_range(m.dtheta) && angle_in_range(m.pitch) && angle_in_range(m.roll) &&
        angle_in_range(m.pitch + m.dpitch) && angle_in_range(m.roll + m.droll))) {
    WarpCoeffs off;
    for (float& v : off.h) v = 0.0f;
    off.h[2] = -1.0f;  // r' = -1 for every cell
    return off;
  }
  double s, c;
  portable_sincos(static_cast<double>(m.dtheta), &s, &c);
  const double res = static_cast<double>(g.res);
  const double x0 = static_cast<double>(g.x_max) - 0.5 * res;  // x(0)
  const double y0 = static_cast<double>(g.y_max) - 0.5 * res;  // y(0)
  const double tx = static_cast<double>(m.dx);
  const double ty = static_cast<double>(m.dy);
  // q = R^T (p - t) in homogeneous road coordinates.
  const double M[9] = {c, s, -(c * tx + s * ty), -s, c, s * tx - c * ty, 0.0, 0.0, 1.0};
  // (r', c') = ((x_max - qx) / res - 0.5, (y_max - qy) / res - 0.5).
  const double Cinv[9] = {-g.inv_res, 0.0, x0 * g.inv_res, 0.0, -g.inv_res, y0 * g.inv_res, 0.0, 0.0, 1.0};
  double H[9];
  double T1[9];
  const bool plane = g.plane_h > 0.0f && (m.pitch != 0.0f || m.dpitch != 0.0f || m.roll != 0.0f || m.droll != 0.0f);
  if (!plane) {
    const double A[9] = {-res, 0.0, x0, 0.0, -res, y0, 0.0, 0.0, 1.0};  // cell -> metres
    mat3_mul(M, A, T1);
    mat3_mul(Cinv, T1, H);
  } else {
    const double h = static_cast<double>(g.plane_h);
    const double B[9] = {-res, 0.0, x0, 0.0, -res, y0, 0.0, 0.0, -h};
    const double D[9] = {1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, -1.0 / h};
    const double E[9] = {1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, -h};
    double A1[9], A2[9], A2t[9], T2[9];
    attitude_matrix(static_cast<double>(m.roll), static_cast<double>(m.pitch), A1);
    attitude_matrix(static_cast<double>(m.roll) + static_cast<double>(m.droll),
                    static_cast<double>(m.pitch) + static_cast<double>(m.dpitch), A2);
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) A2t[3 * i + j] = A2[3 * j + i];
    mat3_mul(A1, B, T1);   // turned ray
    mat3_mul(D, T1, T2);   // true road point p
    mat3_mul(M, T2, T1);   // q
    mat3_mul(E, T1, T2);   // ray to q
    mat3_mul(A2t, T2, T1); // as frame k+1's nominal camera sees it
    mat3_mul(D, T1, T2);   // q'
    mat3_mul(Cinv, T2, H);
  }
  WarpCoeffs w;
  const double n = 1.0 / H[8];
  for (int i = 0; i < 8; ++i) w.h[i] = static_cast<float>(H[i] * n);
  return w;
}

/// Bilinear sample of a float BEV at fractional cell (r, c). `valid4[i]` is non-zero when cell i
/// and its right, lower and lower-right neighbours are all valid. Returns false outside.
///
/// The bounds are tested on the floats, before the conversion to int: a float beyond int's range
/// (a candidate kilometres away, or an infinity from a warp's horizon) has no defined int value
/// (the host gives INT_MIN, which indexed memory outside the map; the device saturates), so it
/// must never reach the conversion. For 0 <= r < 2^31, r < rows - 1 holds exactly when
/// int(r) < rows - 1, so every in-range sample is decided as before.
EGOGA_HD bool sample_bev(const float* bev, const std::uint8_t* valid4, int rows, int cols, float r,
                         float c, float* out) {
  if (!(r >= 0.0f) || !(c >= 0.0f)) return false;  // also rejects NaN
  if (!(r < static_cast<float>(rows - 1)) || !(c < static_cast<float>(cols - 1))) return false;
  const int r0 = static_cast<int>(r);
  const int c0 = static_cast<int>(c);
  const int i = r0 * cols + c0;
  if (valid4[i] == 0) return false;
  const float fr = r - static_cast<float>(r0);
  const float fc = c - static_cast<float>(c0);
  const float top = bev[i] + fc * (bev[i + 1] - bev[i]);
  const float bot = bev[i + cols] + fc * (bev[i + cols + 1] - bev[i + cols]);
  *out = top + fr * (bot - top);
  return true;
}

/// Bilinear sample of an 8-bit image at (u, v) in pixels (u right, v down; caller ensures
/// 0 <= u <= width-1, 0 <= v <= height-1). The image-to-BEV resampling of every frame.
EGOGA_HD float sample_u8(const std::uint8_t* img, int stride, int width, int height, float u, float v) {
  int u0 = static_cast<int>(u);
  int v0 = static_cast<int>(v);
  if (u0 > width - 2) u0 = width - 2;
  if (v0 > height - 2) v0 = height - 2;
  const float fu = u - static_cast<float>(u0);
  const float fv = v - static_cast<float>(v0);
  const std::uint8_t* p = img + static_cast<std::int64_t>(v0) * stride + u0;
  const float a = static_cast<float>(p[0]);
  const float b = static_cast<float>(p[1]);
  const std::uint8_t* q = p + stride;  // the next row (stride + 1 would overflow int at INT_MAX)
  const float cc = static_cast<float>(q[0]);
  const float d = static_cast<float>(q[1]);
  const float top = a + fu * (b - a);
  const float bot = cc + fu * (d - cc);
  return top + fv * (bot - top);
}

/// BEV value of cell `i`: the mean of its `taps` image samples (tap t at map[t * n + i]).
EGOGA_HD float bev_cell_value(const std::uint8_t* img, int stride, int width, int height, const float* map_u,
                              const float* map_v, int n, int taps, int i) {
  float sum = 0.0f;
  for (int t = 0; t < taps; ++t) {
    const std::int64_t k = static_cast<std::int64_t>(t) * n + i;
    sum += sample_u8(img, stride, width, height, map_u[k], map_v[k]);
  }
  return sum * (1.0f / static_cast<float>(taps));
}

/// Eq. 9-10 for one reference sample: reference value `ref_value` at cell (fr, fc) (row and column
/// as floats), warped by `w` into BEV k+1; adds its squared difference to `acc` when the warped
/// sample falls in the valid part of BEV k+1. The innermost step of both backends.
EGOGA_HD void accumulate_sample(float ref_value, float fr, float fc, const float* cur, const std::uint8_t* valid4,
                                const BevGrid& g, const WarpCoeffs& w, float clamp_sq, CostAccum* acc) {
  const float den = (w.h[6] * fr + w.h[7] * fc) + 1.0f;
  // den is 1 at cell (0, 0) and changes sign on the horizon of frame k+1's tilted camera: a cell at
  // den <= 0 is a ray that meets no road ahead, not a sample (its projective image can land back
  // inside the grid with the sign flipped).
  if (!(den > 0.0f)) return;
  const float inv_d = 1.0f / den;
  const float rs = ((w.h[0] * fr + w.h[1] * fc) + w.h[2]) * inv_d;
  const float cs = ((w.h[3] * fr + w.h[4] * fc) + w.h[5]) * inv_d;
  float v;
  if (!sample_bev(cur, valid4, g.rows, g.cols, rs, cs, &v)) return;
  const float d = ref_value - v;
  const float d2 = d * d;
  const float q = ((d2 < clamp_sq) ? d2 : clamp_sq) * kCostScale;
  // Round to nearest (ties away: the same in both builds) into the integer accumulator.
  acc->sse += static_cast<std::uint64_t>(q + 0.5f);
  acc->count += 1u;
}

/// The vehicle's path ahead on the BEV: the reference cells within `half_width` metres of the arc
/// of curvature `kappa` [1/m, left positive] through the origin, about a centre beside a point `lever`
/// metres behind it (0: the arc that leaves the origin along +x). The cost runs over
/// these cells only: the road the vehicle is about to drive over is road, while the BEV's sides
/// hold kerbs, pavements and parked cars, which stand above the road and so move faster than it
/// on the BEV (they pull the forward estimate up). half_width <= 0: every cell.
struct Corridor {
  float kappa = 0.0f;       ///< path curvature [1/m]
  float half_width = 0.0f;  ///< half width [m]; <= 0 switches the corridor off
  /// A turn at least this sharp (|kappa| >= tight_kappa > 0) keeps its corridor where it leaves the
  /// grid, down to kTightCorridorMinShare of the cells (search_params); 0: such a corridor gives way
  /// to the whole grid like any other. Host-side: in_corridor does not read it.
  float tight_kappa = 0.0f;
  /// The turn's centre lies this far behind the origin [m] (a rear axle that does not slide sideways,
  /// OdometryConfig::lever_arm): the arc through the origin of curvature kappa is centred at
  /// (-lever, +-sqrt(1/kappa^2 - lever^2)) rather than (0, 1/kappa), i.e. turned into the bend.
  float lever = 0.0f;
};

/// The lateral position of the centre of a corridor's circle of signed radius `rc` through the origin
/// whose centre lies `b` behind it: rc itself for b = 0, else sign(rc) sqrt(rc^2 - b^2) (0 for a
/// radius under b).
EGOGA_HD double corridor_centre_y(double rc, double b) {
  if (b == 0.0) return rc;
  const double q = rc * rc - b * b;
  const double s = q > 0.0 ? sqrt(q) : 0.0;
  return rc > 0.0 ? s : -s;
}

/// True when reference cell (fr, fc) lies in the corridor (double arithmetic: the same decision on
/// host and device).
EGOGA_HD bool in_corridor(const BevGrid& g, const Corridor& k, float fr, float fc) {
  if (!(k.half_width > 0.0f)) return true;
  const double x = static_cast<double>(g.x_max) - (static_cast<double>(fr) + 0.5) * static_cast<double>(g.res);
  const double y = static_cast<double>(g.y_max) - (static_cast<double>(fc) + 0.5) * static_cast<double>(g.res);
  double d = y;  // straight ahead: the lateral offset
  const double kappa = static_cast<double>(k.kappa);
  if (kappa > 1e-4 || kappa < -1e-4) {  // distance to the arc: circle of radius 1/kappa centred at (-b, yc)
    const double rc = 1.0 / kappa;
    const double b = static_cast<double>(k.lever);
    const double yc = corridor_centre_y(rc, b);
    const double xb = x + b;
    const double dy = y - yc;
    d = sqrt(xb * xb + dy * dy) - (rc > 0.0 ? rc : -rc);
  }
  return (d < 0.0 ? -d : d) <= static_cast<double>(k.half_width);
}

/// Row and column, as floats, of cell index `cell` of a row-major grid (every backend's reference
/// samples and corridor tests take them from here).
EGOGA_HD void cell_coords(const BevGrid& g, int cell, float* fr, float* fc) {
  const int r = cell / g.cols;
  *fr = static_cast<float>(r);
  *fc = static_cast<float>(cell - r * g.cols);
}

/// Eq. 10 for reference cell index `cell` of BEV k (row-major).
EGOGA_HD void accumulate_cell(const float* ref, const float* cur, const std::uint8_t* valid4,
                              const BevGrid& g, const WarpCoeffs& w, float clamp_sq, int cell, CostAccum* acc) {
  float fr, fc;
  cell_coords(g, cell, &fr, &fc);
  accumulate_sample(ref[cell], fr, fc, cur, valid4, g, w, clamp_sq, acc);
}

/// Eq. 10 over a strided slice of the reference cell list: cells[begin], cells[begin+step], ...,
/// those of them in the corridor. The CPU calls it with (0, n, 1); a CUDA thread with
/// (threadIdx, n, blockDim).
EGOGA_HD CostAccum cost_range(const float* ref, const float* cur, const std::uint8_t* valid4,
                              const BevGrid& g, const WarpCoeffs& w, float clamp_sq, const std::int32_t* cells,
                              int begin, int end, int step, const Corridor& corridor = Corridor{}) {
  CostAccum acc;
  for (int k = begin; k < end; k += step) {
    const int cell = cells[k];
    if (corridor.half_width > 0.0f) {
      float fr, fc;
      cell_coords(g, cell, &fr, &fc);
      if (!in_corridor(g, corridor, fr, fc)) continue;
    }
    accumulate_cell(ref, cur, valid4, g, w, clamp_sq, cell, &acc);
  }
  return acc;
}

/// Mean squared error (grey levels^2) of an accumulator; +infinity below the minimum overlap.
EGOGA_HD double finish_cost(const CostAccum& acc, std::uint32_t min_count) {
  if (acc.count == 0u || acc.count < min_count) return 1.0e300;
  return static_cast<double>(acc.sse) / (static_cast<double>(kCostScale) * static_cast<double>(acc.count));
}

}  // namespace egoga
