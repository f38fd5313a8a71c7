#include "axis_history.h"

#include <algorithm>
#include <cmath>
#include <limits>

namespace tiltmap::sync {

void AxisHistory::add_move(const AxisMove& m) {
  moves_.push_back(m);
  while (moves_.size() > max_moves_) moves_.pop_front();
}

double AxisHistory::position(int64_t base_utime, double dt) const {
  Cursor c(*this, base_utime);
  return c.position(dt);
}

bool AxisHistory::quadratic_over(int64_t base, double span_s, double c[3]) const {
  auto it =
      std::upper_bound(moves_.begin(), moves_.end(), base, [](int64_t t, const AxisMove& m) { return t < m.t0_utime; });
  // A move starting inside the span: two pieces.
  if (it != moves_.end() && (it->t0_utime - base) * 1e-6 <= span_s) return false;
  if (it == moves_.begin()) {
    const double p = moves_.empty() ? rest_ : moves_.front().profile.params().from;
    c[0] = p;
    c[1] = c[2] = 0;
    return true;
  }
  const AxisMove& m = *(it - 1);
  const double tau_a = (base - m.t0_utime) * 1e-6;
  return m.profile.quadratic_over(tau_a, tau_a + span_s, c);
}

void AxisHistory::piece_at(int64_t base, double dt, double c[3], double* until_dt) const {
  const int64_t t = base + static_cast<int64_t>(std::floor(dt * 1e6));
  auto it =
      std::upper_bound(moves_.begin(), moves_.end(), t, [](int64_t x, const AxisMove& m) { return x < m.t0_utime; });
  const double next = it != moves_.end() ? (it->t0_utime - base) * 1e-6 : std::numeric_limits<double>::infinity();
  if (it == moves_.begin()) {
    c[0] = moves_.empty() ? rest_ : moves_.front().profile.params().from;
    c[1] = c[2] = 0;
    *until_dt = next;
    return;
  }
  const AxisMove& m = *(it - 1);
  const double start = (m.t0_utime - base) * 1e-6;
  double until_tau;
  m.profile.piece_at(dt - start, c, &until_tau);
  *until_dt = std::min(next, start + until_tau);
}

bool AxisHistory::moving_during(int64_t a, int64_t b) const {
  for (size_t k = 0; k < moves_.size(); ++k) {
    const AxisMove& m = moves_[k];
    if (m.profile.duration() <= 0) continue;
    int64_t end = m.end_utime();
    if (k + 1 < moves_.size()) end = std::min(end, moves_[k + 1].t0_utime);
    if (m.t0_utime <= b && end >= a) return true;
  }
  return false;
}

AxisHistory::Cursor::Cursor(const AxisHistory& h, int64_t base_utime) : h_(h), base_(base_utime) {
  // The first move starting after base (binary search over t0).
  auto it = std::upper_bound(h_.moves_.begin(), h_.moves_.end(), base_utime,
                             [](int64_t t, const AxisMove& m) { return t < m.t0_utime; });
  k_ = static_cast<size_t>(it - h_.moves_.begin());
  next_t0_ = k_ < h_.moves_.size() ? (h_.moves_[k_].t0_utime - base_) * 1e-6 : std::numeric_limits<double>::infinity();
  cur_t0_ = k_ > 0 ? (h_.moves_[k_ - 1].t0_utime - base_) * 1e-6 : 0.0;
}

void AxisHistory::Cursor::advance(double dt) {
  while (dt >= next_t0_) {
    cur_t0_ = next_t0_;
    ++k_;
    next_t0_ =
        k_ < h_.moves_.size() ? (h_.moves_[k_].t0_utime - base_) * 1e-6 : std::numeric_limits<double>::infinity();
  }
}

double AxisHistory::Cursor::position(double dt) {
  if (dt >= next_t0_) advance(dt);
  if (k_ == 0) {
    // Before every known move: at rest where the state said, else where the first move starts.
    if (h_.has_rest_ && h_.moves_.empty()) return h_.rest_;
    return h_.moves_.empty() ? h_.rest_ : h_.moves_.front().profile.params().from;
  }
  return h_.moves_[k_ - 1].profile.position(dt - cur_t0_);
}

}  // namespace tiltmap::sync
