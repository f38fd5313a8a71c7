// Position of one PTU axis during one commanded move (docs/design.md §4, corrected eq. 6.8 and 6.10).
//
// The stepper starts and stops without a ramp up to its base speed vb, and changes speed at the
// acceleration a above it.  From rest that gives the three cases of docs/design.md §4: constant speed
// (v <= vb), triangle (the move is too short to reach v) and trapezoid.  A move that replaces one
// in its middle starts at the speed the axis already had along the new direction (start_speed;
// negative: going the other way).  The mid-move model is the one of the PTU driver
// (services/ptu_driver/profile.py), judged against devsim's own stepper physics by tests/unit/test_ptu_physics.py:
//   - v <= vb: constant speed v from the start, whatever the axis was doing;
//   - going away faster than vb: brake at a to vb, stop, then start again from rest;
//   - otherwise from w = max(start_speed, vb): accelerate or brake at a to v, cruise, brake at a to
//     vb exactly at the target and stop; too short for v: a triangle with peak
//     vm = sqrt((2aD + w² + vb²)/2); too short even to brake: brake all the way to the target.
// Before the move the axis is at `from`, after it at `to`.
#pragma once
#include <array>

namespace tiltmap::sync {

struct MoveParams {
  double from = 0, to = 0;  // rad (or any unit, consistently)
  double speed = 0;         // programmed speed v > 0
  double base_speed = 0;    // vb >= 0
  double accel = 0;         // a > 0 (<= 0: instantaneous speed changes)
  double start_speed = 0;   // along the new direction; negative: moving away from `to`
};

class TiltProfile {
 public:
  TiltProfile() = default;
  explicit TiltProfile(const MoveParams& p);

  // Position at tau seconds after the move's start t0.
  double position(double tau) const;
  // Signed speed (along from->to positive when to > from) at tau.
  double velocity(double tau) const;
  double duration() const { return duration_; }
  // If the position over [tau_a, tau_b] is one quadratic (one piece of constant acceleration, or
  // at rest before/after the move): position(tau_a + u) = c[0] + c[1]·u + c[2]·u².
  bool quadratic_over(double tau_a, double tau_b, double c[3]) const;
  // The piece of constant acceleration at tau: position(tau + u) = c[0] + c[1]·u + c[2]·u² for
  // tau + u < *until (the next change of phase; +inf after the end).
  void piece_at(double tau, double c[3], double* until) const;
  const MoveParams& params() const { return p_; }

 private:
  // A piece of constant acceleration, in distance along the move's direction.
  struct Segment {
    double t = 0, d = 0, w = 0, acc = 0;
  };
  MoveParams p_;
  double dir_ = 1;  // s = sign(to - from)
  double duration_ = 0;
  std::array<Segment, 6> seg_{};
  int nseg_ = 0;
  void add(double& t, double& d, double& w, double acc, double dt);
};

}  // namespace tiltmap::sync
