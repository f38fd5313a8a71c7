#include "pose_history.h"

#include <algorithm>
#include <cmath>
#include <limits>

namespace tiltmap::sync {
namespace {
double wrap(double a) { return std::remainder(a, 2.0 * M_PI); }
}  // namespace

void PoseHistory::add(const Pose2D& p) {
  poses_.push_back(p);
  while (poses_.size() > max_poses_) poses_.pop_front();
}

bool PoseHistory::static_during(int64_t a, int64_t b) const {
  if (poses_.size() <= 1) {
    return poses_.empty() || (poses_[0].vx == 0 && poses_[0].vy == 0 && poses_[0].omega == 0) || b < poses_[0].utime;
  }
  const Pose2D& last = poses_.back();
  if (b > last.utime && (last.vx != 0 || last.vy != 0 || last.omega != 0)) return false;
  // Poses from the one before a to the one after b must all be equal.
  auto lo = std::upper_bound(poses_.begin(), poses_.end(), a, [](int64_t t, const Pose2D& p) { return t < p.utime; });
  if (lo != poses_.begin()) --lo;
  auto hi = std::upper_bound(poses_.begin(), poses_.end(), b, [](int64_t t, const Pose2D& p) { return t < p.utime; });
  if (hi != poses_.end()) ++hi;
  for (auto it = lo; it != hi; ++it)
    if (it->x != lo->x || it->y != lo->y || it->theta != lo->theta) return false;
  return true;
}

// k = index of the first pose with utime > t (t = base + t_rel_s).
void PoseHistory::interpolate(size_t k, double t_rel_s, int64_t base, double* x, double* y, double* th) const {
  if (poses_.empty()) {
    *x = initial_.x;
    *y = initial_.y;
    *th = initial_.theta;
    return;
  }
  if (k == 0) {
    *x = poses_[0].x;
    *y = poses_[0].y;
    *th = poses_[0].theta;
    return;
  }
  const Pose2D& p = poses_[k - 1];
  const double since = t_rel_s - (p.utime - base) * 1e-6;
  if (k == poses_.size()) {
    const double dt = std::clamp(since, 0.0, max_extra_s_);
    const double c = std::cos(p.theta), s = std::sin(p.theta);
    *x = p.x + (c * p.vx - s * p.vy) * dt;
    *y = p.y + (s * p.vx + c * p.vy) * dt;
    *th = wrap(p.theta + p.omega * dt);
    return;
  }
  const Pose2D& q = poses_[k];
  const double span = (q.utime - p.utime) * 1e-6;
  const double f = span > 0 ? std::clamp(since / span, 0.0, 1.0) : 1.0;
  *x = p.x + f * (q.x - p.x);
  *y = p.y + f * (q.y - p.y);
  *th = wrap(p.theta + f * wrap(q.theta - p.theta));
}

Pose2D PoseHistory::at(int64_t utime) const {
  Cursor c(*this, utime);
  Pose2D out;
  out.utime = utime;
  c.at(0.0, &out.x, &out.y, &out.theta);
  return out;
}

PoseHistory::Cursor::Cursor(const PoseHistory& h, int64_t base) : h_(h), base_(base) {
  auto it = std::upper_bound(h_.poses_.begin(), h_.poses_.end(), base,
                             [](int64_t t, const Pose2D& p) { return t < p.utime; });
  k_ = static_cast<size_t>(it - h_.poses_.begin());
  set_next();
}

void PoseHistory::Cursor::set_next() {
  next_dt_ = k_ < h_.poses_.size() ? (h_.poses_[k_].utime - base_) * 1e-6 : std::numeric_limits<double>::infinity();
}

void PoseHistory::Cursor::at(double dt, double* x, double* y, double* th) {
  while (dt >= next_dt_) {
    ++k_;
    set_next();
  }
  h_.interpolate(k_, dt, base_, x, y, th);
}

}  // namespace tiltmap::sync
