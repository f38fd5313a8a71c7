// What one PTU axis did: the moves the driver announced (PTU_MOTION), newest last, and the last
// position it reported at rest (PTU_STATE) for the time before any known move.
#pragma once
#include <cstddef>
#include <cstdint>
#include <deque>

#include "tilt_profile.h"

namespace tiltmap::sync {

struct AxisMove {
  int64_t t0_utime = 0;  // the move's start (docs/design.md §4: mean of before/after the command)
  int64_t request_id = 0;
  TiltProfile profile;
  int64_t end_utime() const { return t0_utime + static_cast<int64_t>(profile.duration() * 1e6); }
};

class AxisHistory {
 public:
  explicit AxisHistory(size_t max_moves = 256) : max_moves_(max_moves) {}

  // Moves must come in t0 order (the caller rejects the others).
  void add_move(const AxisMove& m);
  void set_rest_position(double pos) {
    rest_ = pos;
    has_rest_ = true;
  }
  bool known() const { return has_rest_ || !moves_.empty(); }
  bool empty() const { return moves_.empty(); }
  const AxisMove* last() const { return moves_.empty() ? nullptr : &moves_.back(); }

  // Position at base_utime + dt (s).
  double position(int64_t base_utime, double dt) const;
  // If the position over [base, base + span_s] is one quadratic in dt = t − base (see
  // TiltProfile::quadratic_over), its coefficients: the fast path of a scan.
  bool quadratic_over(int64_t base_utime, double span_s, double c[3]) const;
  // The quadratic piece in force at base + dt: position(base + dt + u) = c[0] + c[1]·u + c[2]·u²
  // while dt + u < *until_dt (a change of phase or the next move).
  void piece_at(int64_t base_utime, double dt, double c[3], double* until_dt) const;
  // Whether the axis moves at any time in [a, b] (utime).
  bool moving_during(int64_t a_utime, int64_t b_utime) const;

  // Walks forward in time through the history; every call's time must be >= the previous one.
  class Cursor {
   public:
    Cursor(const AxisHistory& h, int64_t base_utime);
    double position(double dt);

   private:
    const AxisHistory& h_;
    int64_t base_;
    size_t k_ = 0;    // index of the first move with t0 > t (moves_[k_-1] is in force)
    double next_t0_;  // dt of moves_[k_].t0 from base (inf when none)
    double cur_t0_;   // dt of the move in force
    void advance(double dt);
  };

 private:
  size_t max_moves_;
  std::deque<AxisMove> moves_;
  double rest_ = 0;
  bool has_rest_ = false;
};

}  // namespace tiltmap::sync
