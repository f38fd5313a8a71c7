#include "scan_converter.h"

#include <cmath>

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

}  // namespace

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
    : mount_(mount), opt_(options) {}

void ScanConverter::ensure_table(const ScanTiming& t, int n) {
  if (t.first_step == tab_first_ && t.cluster == tab_cluster_ && n == tab_n_) return;
  tab_first_ = t.first_step;
  tab_cluster_ = t.cluster;
  tab_n_ = n;
  cosL_.resize(n);
  sinL_.resize(n);
  step_.resize(n);
  for (int i = 0; i < n; ++i) {
    step_[i] = t.centre_step(i);
    const double L = beam_angle(step_[i], mount_.upside_down);
    cosL_[i] = std::cos(L);
    sinL_[i] = std::sin(L);
  }
}

ConvertStatus ScanConverter::convert(const ScanData& scan, const AxisHistory& pan,
                                     const AxisHistory& tilt, const PoseHistory& poses,
                                     PointBuffer* out, bool naive) {
  out->clear();
  if (!pan.known() || !tilt.known()) return ConvertStatus::kUnknownAxes;
  const int n = scan.n;
  ensure_table(scan.timing, n);
  const double step_dt = scan.timing.period_s / ScanTiming::kStepsPerRevolution;
  const int64_t t_s = scan.start_utime;
  const int64_t t_end = t_s + static_cast<int64_t>(scan.timing.period_s * 1e6);

  if (opt_.algorithm == Algorithm::kStopAndGo &&
      (pan.moving_during(t_s, t_end) || tilt.moving_during(t_s, t_end)))
    return ConvertStatus::kMoving;
  const bool per_beam = opt_.algorithm == Algorithm::kPerBeam;

  out->xyz.reserve(3 * n);
  out->variance.reserve(n);
  out->dt.reserve(n);
  out->origin_index.reserve(n);

  AxisHistory::Cursor pan_c(pan, t_s), tilt_c(tilt, t_s);
  PoseHistory::Cursor pose_c(poses, t_s);
  const bool pose_static = !per_beam || poses.static_during(t_s, t_end);
  double rx, ry, rth;
  pose_c.at(0.0, &rx, &ry, &rth);
  // One pan/tilt for the scan (algorithms 1 and 2): at its start.
  double H = pan_c.position(0.0), V = tilt_c.position(0.0);
  SinCosTracker trP, trV;
  double cP, sP, cV, sV;
  trP.eval(H + rth, &cP, &sP);
  trV.eval(V, &cV, &sV);

  const double tol2 = opt_.origin_tolerance_m * opt_.origin_tolerance_m;
  const double min_mm = opt_.min_range_m * 1e3, max_mm = opt_.max_range_m * 1e3;
  double last_o[3] = {1e300, 1e300, 1e300};
  int32_t origin_k = -1;
  for (int i = 0; i < n; ++i) {
    const int32_t r_mm = scan.ranges_mm[i];
    if (r_mm < min_mm) {
      if (r_mm >= 0 && r_mm < 20) ++out->dropped_code[r_mm];
      else ++out->dropped_invalid;
      continue;
    }
    if (r_mm > max_mm) {
      ++out->dropped_far;
      continue;
    }
    const double dt = step_[i] * step_dt;
    const double r = r_mm * 1e-3;
    if (per_beam) {
      if (!pose_static) pose_c.at(dt, &rx, &ry, &rth);
      H = pan_c.position(dt);
      V = tilt_c.position(dt);
    }
    double p[3], o[3];
    if (naive) {
      const double L = beam_angle(step_[i], mount_.upside_down);
      Eigen::Vector3d ov;
      const Eigen::Vector3d pv = naive_beam_point(mount_, H + rth, V, L, r, rx, ry, &ov);
      for (int k = 0; k < 3; ++k) { p[k] = pv[k]; o[k] = ov[k]; }
    } else {
      if (per_beam) {
        trP.eval(H + rth, &cP, &sP);
        trV.eval(V, &cV, &sV);
      }
      beam_point(mount_, cP, sP, cV, sV, cosL_[i], sinL_[i], r, rx, ry, p, o);
    }
    const double dx = o[0] - last_o[0], dy = o[1] - last_o[1], dz = o[2] - last_o[2];
    if (dx * dx + dy * dy + dz * dz > tol2) {
      for (int k = 0; k < 3; ++k) {
        last_o[k] = o[k];
        out->origins.push_back(static_cast<float>(o[k]));
      }
      ++origin_k;
    }
    for (int k = 0; k < 3; ++k) out->xyz.push_back(static_cast<float>(p[k]));
    out->variance.push_back(static_cast<float>(range_variance(r)));
    out->dt.push_back(static_cast<float>(dt));
    out->origin_index.push_back(origin_k);
  }
  return ConvertStatus::kOk;
}

}  // namespace tiltmap::sync
