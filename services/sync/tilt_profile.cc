#include "tilt_profile.h"

#include <algorithm>
#include <cmath>

namespace tiltmap::sync {

void TiltProfile::add(double& t, double& d, double& w, double acc, double dt) {
  if (!(dt > 0)) return;
  seg_[nseg_++] = Segment{t, d, w, acc};
  d += w * dt + 0.5 * acc * dt * dt;
  w += acc * dt;
  t += dt;
}

TiltProfile::TiltProfile(const MoveParams& p) : p_(p) {
  const double D = std::fabs(p.to - p.from);
  dir_ = p.to >= p.from ? 1.0 : -1.0;
  const double v = std::max(p.speed, 1e-12);
  const double vb = std::max(p.base_speed, 0.0);
  const bool ramps = p.accel > 0 && std::isfinite(p.accel);
  const double a = ramps ? p.accel : 1.0;  // unused when !ramps
  double t = 0, d = 0, w = p.start_speed;

  // 1. Moving away from the target faster than the base speed: brake to -vb first.
  if (ramps && w < -vb) add(t, d, w, a, (-vb - w) / a);
  // 2. Within the base speed (or no ramps at all) the speed steps at once.
  if (!ramps || std::fabs(w) <= vb) w = std::min(v, ramps ? vb : v);
  const double R = D - d;  // distance left (d <= 0 after a reversal)

  if (!ramps || (w <= vb && v <= vb)) {
    // Constant speed (v <= vb, or no acceleration limit): DESIGN §4 first case.
    if (R > 0) add(t, d, w, 0.0, R / w);
  } else {
    auto brake_dist = [&](double x) { return x > vb ? (x * x - vb * vb) / (2 * a) : 0.0; };
    const double target_a = std::max(v, vb);  // phase A: towards v (below vb the speed steps)
    const double dA = std::fabs(target_a * target_a - w * w) / (2 * a);
    const double dC = brake_dist(v);
    if (brake_dist(w) > R) {
      // Too close to brake to vb: brake until the target, stop there.
      double disc = std::max(w * w - 2 * a * R, 0.0);
      add(t, d, w, -a, (w - std::sqrt(disc)) / a);
    } else if (v < vb) {
      // Brake to vb, step down to v, cruise, stop.
      add(t, d, w, -a, (w - vb) / a);
      w = v;
      add(t, d, w, 0.0, (D - d) / v);
    } else if (dA + dC <= R) {
      // Trapezoid: to v, cruise, brake to vb.
      add(t, d, w, target_a > w ? a : -a, std::fabs(target_a - w) / a);
      w = target_a;
      add(t, d, w, 0.0, (R - dA - dC) / v);
      add(t, d, w, -a, (v - vb) / a);
    } else {
      // Triangle from the current speed w (< v): peak vm, then brake to vb.
      double vm = std::sqrt(a * R + 0.5 * (w * w + vb * vb));
      vm = std::max(vm, w);
      add(t, d, w, a, (vm - w) / a);
      add(t, d, w, -a, (vm - vb) / a);
    }
  }
  duration_ = t;
}

double TiltProfile::position(double tau) const {
  if (!(tau > 0)) return p_.from;
  if (tau >= duration_ || nseg_ == 0) return p_.to;
  int k = nseg_ - 1;
  while (k > 0 && seg_[k].t > tau) --k;
  const Segment& s = seg_[k];
  const double dt = tau - s.t;
  return p_.from + dir_ * (s.d + s.w * dt + 0.5 * s.acc * dt * dt);
}

double TiltProfile::velocity(double tau) const {
  if (!(tau > 0) || tau >= duration_ || nseg_ == 0) return 0.0;
  int k = nseg_ - 1;
  while (k > 0 && seg_[k].t > tau) --k;
  return dir_ * (seg_[k].w + seg_[k].acc * (tau - seg_[k].t));
}

}  // namespace tiltmap::sync
