#include "scan_converter.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include "tiltmap/simd.h"

namespace tiltmap::sync {
namespace {

// cos/sin of an angle that changes little from one reading to the next: a Taylor series of
// degree 6 around an anchor (|δ| < 0.05 rad: error < 1e-12), re-anchored with the library
// functions when the angle drifts further.  Saves two library calls per angle per beam.
class SinCosTracker {
 public:
  void eval(double a, double* c, double* s) {
    double d = a - a0_;
    if (!(std::fabs(d) < kMaxDelta)) {
      a0_ = a;
      c0_ = std::cos(a);
      s0_ = std::sin(a);
      d = 0;
    }
    const double d2 = d * d;
    const double cd = 1.0 - d2 * (0.5 - d2 * (1.0 / 24 - d2 * (1.0 / 720)));
    const double sd = d * (1.0 - d2 * (1.0 / 6 - d2 * (1.0 / 120)));
    *c = c0_ * cd - s0_ * sd;
    *s = s0_ * cd + c0_ * sd;
  }

 private:
  static constexpr double kMaxDelta = 0.05;
  double a0_ = 1e300, c0_ = 1, s0_ = 0;
};

// The whole scan at once for the common case (pan and robot still, the tilt one quadratic of
// time per piece): no branches, single precision (the output is float; the error stays under a
// micrometre at 5.6 m), so the compiler vectorises it (and an AVX2 clone is picked at run time).
struct ScanKernel {
  const float* step_dt;  // time of each reading after step 0 (s)
  const float* cL;
  const float* sL;
  const int32_t* ranges_mm;
  int i0, i1;             // the readings of one piece of the tilt's motion
  float dt0, c0, c1, c2;  // tilt − Vmid = c0 + u·(c1 + u·c2), u = dt − dt0
  float cVm, sVm, cP, sP, rx, ry, h0, back, up;
  float V_rel_lo, inv_tol;  // origin bucket = floor((tilt − Vmid − V_rel_lo) / tol)
};

TILTMAP_TARGET_CLONES
void run_kernel(const ScanKernel& k, float* __restrict X, float* __restrict Y, float* __restrict Z,
                float* __restrict VAR, int32_t* __restrict OI) {
  // Locals, so the compiler knows the stores cannot change them (and vectorises the loop).
  const float* __restrict tdt = k.step_dt;
  const float* __restrict cL = k.cL;
  const float* __restrict sL = k.sL;
  const int32_t* __restrict ranges = k.ranges_mm;
  const float dt0 = k.dt0, c0 = k.c0, c1 = k.c1, c2 = k.c2, cVm = k.cVm, sVm = k.sVm;
  const float cP = k.cP, sP = k.sP, rx = k.rx, ry = k.ry, h0 = k.h0, back = k.back, up = k.up;
  const float V_rel_lo = k.V_rel_lo, inv_tol = k.inv_tol;
  const int i0 = k.i0, i1 = k.i1;
  for (int i = i0; i < i1; ++i) {
    const float u = tdt[i] - dt0;
    const float d = c0 + u * (c1 + u * c2), d2 = d * d;  // tilt − Vmid, |d| <= 0.1
    const float cd = 1.0f - d2 * (0.5f - d2 * (1.0f / 24 - d2 * (1.0f / 720)));
    const float sd = d * (1.0f - d2 * (1.0f / 6 - d2 * (1.0f / 120)));
    const float cV = cVm * cd - sVm * sd, sV = sVm * cd + cVm * sd;
    const float r = static_cast<float>(ranges[i]) * 1e-3f;
    const float fwd = r * cL[i] - back;
    const float q0 = cV * fwd - up * sV;
    const float lat = r * sL[i];
    X[i] = rx + (cP * q0 - sP * lat);
    Y[i] = ry + (sP * q0 + cP * lat);
    Z[i] = h0 + (sV * fwd + up * cV);
    // σ = max(10 mm, 1 %) (docs/design.md §3), as (a + b + |a − b|)/2: no branch, so it vectorises.
    const float s1 = r * 0.01f;
    const float s = 0.5f * ((s1 + 0.010f) + __builtin_fabsf(s1 - 0.010f));
    VAR[i] = s * s;
    OI[i] = static_cast<int32_t>((d - V_rel_lo) * inv_tol);
  }
}

// Planar x, y, z to interleaved xyz, four points at a time with SSE shuffles (a plain loop
// would store each float on its own).
void interleave_xyz(const float* x, const float* y, const float* z, int n, float* out) {
  int i = 0;
#if defined(TILTMAP_SSE2)
  for (; i + 4 <= n; i += 4) {
    const __m128 vx = _mm_loadu_ps(x + i), vy = _mm_loadu_ps(y + i), vz = _mm_loadu_ps(z + i);
    const __m128 xy0 = _mm_unpacklo_ps(vx, vy);                                        // x0 y0 x1 y1
    const __m128 xy1 = _mm_unpackhi_ps(vx, vy);                                        // x2 y2 x3 y3
    const __m128 t0 = _mm_shuffle_ps(vz, xy0, _MM_SHUFFLE(2, 2, 0, 0));                // z0 z0 x1 x1
    const __m128 t1 = _mm_shuffle_ps(xy0, vz, _MM_SHUFFLE(1, 1, 3, 3));                // y1 y1 z1 z1
    const __m128 t2 = _mm_shuffle_ps(vz, xy1, _MM_SHUFFLE(2, 2, 2, 2));                // z2 z2 x3 x3
    const __m128 t3 = _mm_shuffle_ps(xy1, vz, _MM_SHUFFLE(3, 3, 3, 3));                // y3 y3 z3 z3
    _mm_storeu_ps(out + 3 * i, _mm_shuffle_ps(xy0, t0, _MM_SHUFFLE(2, 0, 1, 0)));      // x0 y0 z0 x1
    _mm_storeu_ps(out + 3 * i + 4, _mm_shuffle_ps(t1, xy1, _MM_SHUFFLE(1, 0, 2, 0)));  // y1 z1 x2 y2
    _mm_storeu_ps(out + 3 * i + 8, _mm_shuffle_ps(t2, t3, _MM_SHUFFLE(2, 0, 2, 0)));   // z2 x3 y3 z3
  }
#endif
  for (; i < n; ++i) {
    out[3 * i] = x[i];
    out[3 * i + 1] = y[i];
    out[3 * i + 2] = z[i];
  }
}

}  // namespace

void PointBuffer::reset_counters() {
  dropped_code.fill(0);
  dropped_invalid = 0;
  dropped_far = 0;
}

void PointBuffer::clear() {
  xyz.clear();
  variance.clear();
  dt.clear();
  origins.clear();
  origin_index.clear();
  dropped_code.fill(0);
  dropped_invalid = 0;
  dropped_far = 0;
}

ScanConverter::ScanConverter(const MountGeometry& mount, const ConverterOptions& options)
    : mount_(mount), opt_(options) {
  // The tilt turn that moves the scan centre (rho from the tilt axis) by the origin tolerance.
  const double rho = std::hypot(mount_.back, mount_.up);
  tol_angle_ = rho > 0 ? 2 * std::asin(std::min(1.0, opt_.origin_tolerance_m / (2 * rho))) : 1e9;
  tol_angle_ = std::max(tol_angle_, 1e-9);
}

void ScanConverter::ensure_table(const ScanTiming& t, int n) {
  if (t.first_step == tab_first_ && t.cluster == tab_cluster_ && n == tab_n_) return;
  tab_first_ = t.first_step;
  tab_cluster_ = t.cluster;
  tab_n_ = n;
  cosL_.resize(n);
  sinL_.resize(n);
  cosLf_.resize(n);
  sinLf_.resize(n);
  kdtf_.clear();
  step_.resize(n);
  for (int i = 0; i < n; ++i) {
    step_[i] = t.centre_step(i);
    const double L = beam_angle(step_[i], mount_.upside_down);
    cosL_[i] = std::cos(L);
    sinL_[i] = std::sin(L);
    cosLf_[i] = static_cast<float>(cosL_[i]);
    sinLf_[i] = static_cast<float>(sinL_[i]);
  }
}

void ScanConverter::fast_scan(const ScanData& scan, const AxisHistory* tilt, double V_fixed, double cP, double sP,
                              double rx, double ry, double min_mm, double max_mm, PointBuffer* out) {
  const int n = scan.n;
  // The kernel writes every reading in place; the invalid ones are squeezed out afterwards.
  kx_.resize(n);
  ky_.resize(n);
  kz_.resize(n);
  out->xyz.resize(3 * static_cast<size_t>(n));
  out->variance.resize(n);
  out->dt.resize(n);
  out->origin_index.resize(n);
  const double step_dt = scan.timing.period_s / ScanTiming::kStepsPerRevolution;
  if (kdt_period_ != scan.timing.period_s || kdtf_.size() != static_cast<size_t>(n)) {
    kdt_period_ = scan.timing.period_s;
    kdtf_.resize(n);
    for (int i = 0; i < n; ++i) kdtf_[i] = static_cast<float>(step_[i] * step_dt);
  }
  const double* step = step_.data();

  // The pieces of the tilt's motion over the scan (one for a still tilt or algorithms 1 and 2),
  // each kept within ±0.1 rad of its middle (the kernel's series).
  struct Piece {
    int i0, i1;
    double dt0, c[3], Vmid;
  };
  Piece pieces[32];
  int npieces = 0;
  double V_lo = 1e300, V_hi = -1e300;
  for (int i0 = 0; i0 < n;) {
    Piece p{i0, n, step[i0] * step_dt, {V_fixed, 0, 0}, 0};
    double until = std::numeric_limits<double>::infinity();
    if (tilt) tilt->piece_at(scan.start_utime, p.dt0, p.c, &until);
    if (until < std::numeric_limits<double>::infinity())
      p.i1 = std::max(i0 + 1, static_cast<int>(std::lower_bound(step + i0, step + n, until / step_dt) - step));
    auto V = [&](double t) {
      const double u = t - p.dt0;
      return p.c[0] + u * (p.c[1] + u * p.c[2]);
    };
    double lo, hi;
    for (;;) {
      const double ta = step[p.i0] * step_dt, tb = step[p.i1 - 1] * step_dt;
      lo = std::min(V(ta), V(tb));
      hi = std::max(V(ta), V(tb));
      if (p.c[2] != 0) {
        const double tv = p.dt0 - p.c[1] / (2 * p.c[2]);
        if (tv > ta && tv < tb) lo = std::min(lo, V(tv)), hi = std::max(hi, V(tv));
      }
      if (hi - lo < 0.2 || p.i1 - p.i0 <= 1) break;
      p.i1 = p.i0 + (p.i1 - p.i0) / 2;
    }
    if (npieces == 32) {  // a pathological history: the general path handles it
      convert_general_ = true;
      return;
    }
    p.Vmid = 0.5 * (lo + hi);
    V_lo = std::min(V_lo, lo);
    V_hi = std::max(V_hi, hi);
    pieces[npieces++] = p;
    i0 = p.i1;
  }

  // Origins: the scan centre sits rho from the tilt axis, so a tilt change dV moves it by the
  // chord 2·rho·sin(dV/2).  Readings are grouped in buckets of tilt `tol_angle` wide (the chord
  // of the tolerance) from the lowest tilt of the scan, each with the origin of its middle tilt:
  // every point's origin is within half the tolerance of its beam's own.
  const double tol_angle = tol_angle_;
  const int nbuckets = static_cast<int>((V_hi - V_lo) / tol_angle) + 1;
  ScanKernel k{kdtf_.data(),
               cosLf_.data(),
               sinLf_.data(),
               scan.ranges_mm,
               0,
               0,
               0,
               0,
               0,
               0,
               1,
               0,
               static_cast<float>(cP),
               static_cast<float>(sP),
               static_cast<float>(rx),
               static_cast<float>(ry),
               static_cast<float>(mount_.h0),
               static_cast<float>(mount_.back),
               static_cast<float>(mount_.up),
               0,
               static_cast<float>(1.0 / tol_angle)};
  for (int j = 0; j < npieces; ++j) {
    const Piece& p = pieces[j];
    k.i0 = p.i0;
    k.i1 = p.i1;
    k.dt0 = static_cast<float>(p.dt0);
    k.c0 = static_cast<float>(p.c[0] - p.Vmid);
    k.c1 = static_cast<float>(p.c[1]);
    k.c2 = static_cast<float>(p.c[2]);
    k.cVm = static_cast<float>(std::cos(p.Vmid));
    k.sVm = static_cast<float>(std::sin(p.Vmid));
    k.V_rel_lo = static_cast<float>(V_lo - p.Vmid);
    run_kernel(k, kx_.data(), ky_.data(), kz_.data(), out->variance.data(), out->origin_index.data());
  }
  out->origins.resize(3 * static_cast<size_t>(nbuckets));
  for (int b = 0; b < nbuckets; ++b) {
    const double V = std::min(V_lo + (b + 0.5) * tol_angle, V_hi);
    double p[3], o[3];
    beam_point(mount_, cP, sP, std::cos(V), std::sin(V), 1, 0, 0, rx, ry, p, o);
    for (int c = 0; c < 3; ++c) out->origins[3 * b + c] = static_cast<float>(o[c]);
  }

  interleave_xyz(kx_.data(), ky_.data(), kz_.data(), n, out->xyz.data());

  // Keep the valid readings (the common case: all of them, nothing to move).
  const int32_t* __restrict ranges = scan.ranges_mm;
  const int32_t lo_mm = static_cast<int32_t>(std::ceil(min_mm)), hi_mm = static_cast<int32_t>(std::floor(max_mm));
  float* X = out->xyz.data();
  float* VAR = out->variance.data();
  float* DT = out->dt.data();
  int32_t* OI = out->origin_index.data();
  const float* kdt = kdtf_.data();
  const int32_t last_bucket = nbuckets - 1;
  int invalid = 0;
  for (int i = 0; i < n; ++i) invalid += (ranges[i] < lo_mm) | (ranges[i] > hi_mm);
  int m = 0;
  if (invalid == 0) {
    std::copy(kdt, kdt + n, DT);
    m = n;
  }
  for (int i = 0; i < n && invalid > 0; ++i) {
    const int32_t r_mm = ranges[i];
    if (r_mm < lo_mm || r_mm > hi_mm) {
      if (r_mm >= 0 && r_mm < 20)
        ++out->dropped_code[r_mm];
      else if (r_mm > hi_mm)
        ++out->dropped_far;
      else
        ++out->dropped_invalid;
      continue;
    }
    if (m != i) {  // in place: m < i, so nothing still needed is overwritten
      X[3 * m] = X[3 * i];
      X[3 * m + 1] = X[3 * i + 1];
      X[3 * m + 2] = X[3 * i + 2];
      VAR[m] = VAR[i];
      OI[m] = OI[i];
    }
    DT[m] = kdt[i];
    ++m;
  }
  for (int j = 0; j < m; ++j) OI[j] = OI[j] < 0 ? 0 : (OI[j] > last_bucket ? last_bucket : OI[j]);
  out->xyz.resize(3 * static_cast<size_t>(m));
  out->variance.resize(m);
  out->dt.resize(m);
  out->origin_index.resize(m);
}

ConvertStatus ScanConverter::convert(const ScanData& scan, const AxisHistory& pan, const AxisHistory& tilt,
                                     const PoseHistory& poses, PointBuffer* out, bool naive) {
  // The arrays are resized, not cleared: no zero-filling of a whole scan's worth each time.
  out->reset_counters();
  if (!pan.known() || !tilt.known()) {
    out->clear();
    return ConvertStatus::kUnknownAxes;
  }
  const int n = scan.n;
  ensure_table(scan.timing, n);
  const double step_dt = scan.timing.period_s / ScanTiming::kStepsPerRevolution;
  const int64_t t_s = scan.start_utime;
  const int64_t t_end = t_s + static_cast<int64_t>(scan.timing.period_s * 1e6);
  // A calibration's clock offset: the axes and the pose are looked up this much later than the
  // readings' stamped times (t_q); the points keep their stamped dt.
  const Calibration& cal = opt_.calibration;
  const bool calibrated = !cal.identity();
  const int64_t t_q = t_s + static_cast<int64_t>(std::llround(cal.time_offset_s * 1e6));

  if (opt_.algorithm == Algorithm::kStopAndGo && (pan.moving_during(t_s, t_end) || tilt.moving_during(t_s, t_end))) {
    out->clear();
    return ConvertStatus::kMoving;
  }
  const bool per_beam = opt_.algorithm == Algorithm::kPerBeam;

  const double span = scan.timing.period_s * 1.001;
  const bool pose_static = !per_beam || poses.static_during(t_q, t_end + (t_q - t_s));
  const double min_mm = opt_.min_range_m * 1e3, max_mm = opt_.max_range_m * 1e3;
  double rx, ry, rth;
  PoseHistory::Cursor pose_c(poses, t_q);
  pose_c.at(0.0, &rx, &ry, &rth);
  // Per beam, the common case is the pan (and the robot) still for the whole scan and the tilt in
  // a few pieces of its move: the vectorised whole-scan path, which evaluates the nominal chain
  // only (a calibrated rig takes the general path below).
  double pq[3] = {0, 0, 0};
  const bool pan_quad = pan.quadratic_over(t_q, per_beam ? span : 0.0, pq);
  if (!naive && !calibrated && pan_quad && pose_static && (!per_beam || (pq[1] == 0 && pq[2] == 0))) {
    const double V0 = per_beam ? 0.0 : tilt.position(t_s, 0.0);
    const double P = pq[0] + rth;
    convert_general_ = false;
    fast_scan(scan, per_beam ? &tilt : nullptr, V0, std::cos(P), std::sin(P), rx, ry, min_mm, max_mm, out);
    if (!convert_general_) return ConvertStatus::kOk;
    out->reset_counters();
  }

  // Output arrays sized for every reading, trimmed at the end (no per-point push_back).
  out->xyz.resize(3 * static_cast<size_t>(n));
  out->variance.resize(n);
  out->dt.resize(n);
  out->origin_index.resize(n);
  out->origins.resize(3 * static_cast<size_t>(n));
  float* X = out->xyz.data();
  float* VAR = out->variance.data();
  float* DT = out->dt.data();
  int32_t* OI = out->origin_index.data();
  float* ORG = out->origins.data();

  AxisHistory::Cursor pan_c(pan, t_q), tilt_c(tilt, t_q);
  // One pan/tilt for the scan (algorithms 1 and 2): at its start.  A calibration's encoder zeros
  // are added to every angle the axes give.
  double H = pan_c.position(0.0) + cal.pan_zero, V = tilt_c.position(0.0) + cal.tilt_zero;
  // Otherwise an axis at rest or in one piece of its move for the whole scan has an angle
  // quadratic in the reading's time, and at rest constant cos/sin.
  double tq[3] = {V, 0, 0};
  pq[0] = H;
  pq[1] = pq[2] = 0;
  const bool pan_q = !per_beam || pan.quadratic_over(t_q, span, pq);
  const bool tilt_quad = !per_beam || tilt.quadratic_over(t_q, span, tq);
  if (per_beam && pan_q) pq[0] += cal.pan_zero;
  if (per_beam && tilt_quad) tq[0] += cal.tilt_zero;
  const bool P_const = !per_beam || (pose_static && pan_q && pq[1] == 0 && pq[2] == 0);
  const bool V_const = !per_beam || (tilt_quad && tq[1] == 0 && tq[2] == 0);
  const bool pan_quad_beams = per_beam && pan_q;
  SinCosTracker trP, trV;
  double cP, sP, cV, sV;
  trP.eval(H + rth, &cP, &sP);
  trV.eval(V, &cV, &sV);
  if (per_beam && V_const) trV.eval(V = tq[0], &cV, &sV);
  if (per_beam && P_const) trP.eval((H = pq[0]) + rth, &cP, &sP);

  const double tol2 = opt_.origin_tolerance_m * opt_.origin_tolerance_m;
  double last_o[3] = {1e300, 1e300, 1e300};
  int32_t origin_k = -1;
  size_t m = 0;
  const double* stepv = step_.data();
  const double* cL = cosL_.data();
  const double* sL = sinL_.data();
  for (int i = 0; i < n; ++i) {
    const int32_t r_mm = scan.ranges_mm[i];
    if (r_mm < min_mm) {
      if (r_mm >= 0 && r_mm < 20)
        ++out->dropped_code[r_mm];
      else
        ++out->dropped_invalid;
      continue;
    }
    if (r_mm > max_mm) {
      ++out->dropped_far;
      continue;
    }
    const double dt = stepv[i] * step_dt;
    const double r = r_mm * 1e-3;
    if (per_beam) {
      if (!pose_static) pose_c.at(dt, &rx, &ry, &rth);
      H = pan_quad_beams ? pq[0] + dt * (pq[1] + dt * pq[2]) : pan_c.position(dt) + cal.pan_zero;
      V = tilt_quad ? tq[0] + dt * (tq[1] + dt * tq[2]) : tilt_c.position(dt) + cal.tilt_zero;
    }
    double p[3], o[3];
    if (naive) {
      const double L = beam_angle(stepv[i], mount_.upside_down);
      Eigen::Vector3d ov;
      const Eigen::Vector3d pv = naive_beam_point(mount_, H + rth, V, L, r, rx, ry, &ov);
      for (int k = 0; k < 3; ++k) {
        p[k] = pv[k];
        o[k] = ov[k];
      }
    } else {
      if (!P_const) trP.eval(H + rth, &cP, &sP);
      if (!V_const) trV.eval(V, &cV, &sV);
      if (calibrated && !cal.geometric_identity())
        calibrated_beam_point(mount_, cal, cP, sP, cV, sV, cL[i], sL[i], r, rx, ry, p, o);
      else
        beam_point(mount_, cP, sP, cV, sV, cL[i], sL[i], r, rx, ry, p, o);
    }
    const double dx = o[0] - last_o[0], dy = o[1] - last_o[1], dz = o[2] - last_o[2];
    if (dx * dx + dy * dy + dz * dz > tol2) {
      ++origin_k;
      for (int k = 0; k < 3; ++k) {
        last_o[k] = o[k];
        ORG[3 * origin_k + k] = static_cast<float>(o[k]);
      }
    }
    X[3 * m] = static_cast<float>(p[0]);
    X[3 * m + 1] = static_cast<float>(p[1]);
    X[3 * m + 2] = static_cast<float>(p[2]);
    VAR[m] = static_cast<float>(range_variance(r));
    DT[m] = static_cast<float>(dt);
    OI[m] = origin_k;
    ++m;
  }
  out->xyz.resize(3 * m);
  out->variance.resize(m);
  out->dt.resize(m);
  out->origin_index.resize(m);
  out->origins.resize(3 * static_cast<size_t>(origin_k + 1));
  return ConvertStatus::kOk;
}

}  // namespace tiltmap::sync
