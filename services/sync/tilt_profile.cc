#include "tilt_profile.h"

#include <algorithm>
#include <cmath>
#include <limits>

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

  if (!ramps || v <= vb) {
    // Constant speed (DESIGN §4 first case): speed changes at or below vb are instant, and the
    // shared model (services/ptu_driver/profile.py) keeps v whatever the axis was doing.
    if (D > 0) add(t, d, w = v, 0.0, D / v);
  } else {
    // 1. Going away from the target faster than vb: brake to vb, stop, then start from rest.
    if (w < 0) {
      w = -w;
      if (w > vb) {
        const double dur = (w - vb) / a;
        w = -w;
        add(t, d, w, a, dur);
      }
      w = vb;
    } else {
      // 2. From rest or slower than vb: the stepper starts at vb without a ramp.
      w = std::max(w, vb);
    }
    const double R = D - d;  // distance left (d <= 0 after a reversal)
    const double dA = std::fabs(v * v - w * w) / (2 * a);
    const double dC = (v * v - vb * vb) / (2 * a);
    if (R <= 0) {
      // nothing left to do
    } else if (dA + dC <= R) {
      // 3. Trapezoid: to v (accelerating or braking), cruise, brake to vb, stop at the target.
      add(t, d, w, v > w ? a : -a, std::fabs(v - w) / a);
      w = v;
      add(t, d, w, 0.0, (R - dA - dC) / v);
      add(t, d, w, -a, (v - vb) / a);
    } else {
      const double vm = std::sqrt((2 * a * R + w * w + vb * vb) / 2);
      if (vm < w) {
        // Too close even to brake to vb: brake all the way and stop at the target.
        const double u_end = std::sqrt(std::max(w * w - 2 * a * R, 0.0));
        add(t, d, w, -a, (w - u_end) / a);
      } else {
        // Triangle from the current speed: peak vm, then brake to vb.
        add(t, d, w, a, (vm - w) / a);
        add(t, d, w, -a, (vm - vb) / a);
      }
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

bool TiltProfile::quadratic_over(double tau_a, double tau_b, double c[3]) const {
  auto constant = [&](double p) {
    c[0] = p;
    c[1] = c[2] = 0;
    return true;
  };
  if (!(tau_b > 0)) return constant(p_.from);
  if (tau_a >= duration_ || nseg_ == 0) return constant(p_.to);
  if (!(tau_a > 0) || tau_b >= duration_) return false;
  int k = nseg_ - 1;
  while (k > 0 && seg_[k].t > tau_a) --k;
  if (k + 1 < nseg_ && seg_[k + 1].t <= tau_b) return false;
  const Segment& s = seg_[k];
  const double u0 = tau_a - s.t;
  // from + dir·(d + w·(u0 + u) + acc/2·(u0 + u)²)
  c[0] = p_.from + dir_ * (s.d + s.w * u0 + 0.5 * s.acc * u0 * u0);
  c[1] = dir_ * (s.w + s.acc * u0);
  c[2] = dir_ * 0.5 * s.acc;
  return true;
}

void TiltProfile::piece_at(double tau, double c[3], double* until) const {
  if (tau < 0 && nseg_ > 0) {
    c[0] = p_.from;
    c[1] = c[2] = 0;
    *until = 0;
    return;
  }
  if (tau >= duration_ || nseg_ == 0) {
    c[0] = p_.to;
    c[1] = c[2] = 0;
    *until = std::numeric_limits<double>::infinity();
    return;
  }
  int k = nseg_ - 1;
  while (k > 0 && seg_[k].t > tau) --k;
  const Segment& s = seg_[k];
  const double u0 = tau - s.t;
  c[0] = p_.from + dir_ * (s.d + s.w * u0 + 0.5 * s.acc * u0 * u0);
  c[1] = dir_ * (s.w + s.acc * u0);
  c[2] = dir_ * 0.5 * s.acc;
  *until = k + 1 < nseg_ ? seg_[k + 1].t : duration_;
}

double TiltProfile::velocity(double tau) const {
  if (!(tau > 0) || tau >= duration_ || nseg_ == 0) return 0.0;
  int k = nseg_ - 1;
  while (k > 0 && seg_[k].t > tau) --k;
  return dir_ * (seg_[k].w + seg_[k].acc * (tau - seg_[k].t));
}

}  // namespace tiltmap::sync
