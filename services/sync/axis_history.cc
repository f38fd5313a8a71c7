#include "axis_history.h"

#include <algorithm>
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
  next_t0_ = k_ < h_.moves_.size() ? (h_.moves_[k_].t0_utime - base_) * 1e-6
                                   : std::numeric_limits<double>::infinity();
  cur_t0_ = k_ > 0 ? (h_.moves_[k_ - 1].t0_utime - base_) * 1e-6 : 0.0;
}

void AxisHistory::Cursor::advance(double dt) {
  while (dt >= next_t0_) {
    cur_t0_ = next_t0_;
    ++k_;
    next_t0_ = k_ < h_.moves_.size() ? (h_.moves_[k_].t0_utime - base_) * 1e-6
                                     : std::numeric_limits<double>::infinity();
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
