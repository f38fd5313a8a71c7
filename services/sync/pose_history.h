// The robot's pose on the floor over time (ROBOT_POSE), interpolated at any instant: linear in
// x, y and in the heading (the short way round).  Before the first pose: the first one (or the
// configured initial pose when none came); after the last: extrapolated with its velocities for
// at most `max_extrapolation_s`, then held.
#pragma once
#include <cstddef>
#include <cstdint>
#include <deque>

namespace tiltmap::sync {

struct Pose2D {
  int64_t utime = 0;
  double x = 0, y = 0, theta = 0;    // m, m, rad
  double vx = 0, vy = 0, omega = 0;  // robot frame, m/s, rad/s
};

class PoseHistory {
 public:
  explicit PoseHistory(Pose2D initial, size_t max_poses = 4096, double max_extrapolation_s = 0.2)
      : initial_(initial), max_poses_(max_poses), max_extra_s_(max_extrapolation_s) {}

  // Poses must come in utime order (the caller rejects the others).
  void add(const Pose2D& p);
  size_t size() const { return poses_.size(); }
  // Whether every pose in [a, b] (and the ones around) is the same: then one pose serves a scan.
  bool static_during(int64_t a_utime, int64_t b_utime) const;
  Pose2D at(int64_t utime) const;

  // Walks forward in time; every call's time must be >= the previous one.
  class Cursor {
   public:
    Cursor(const PoseHistory& h, int64_t base_utime);
    void at(double dt, double* x, double* y, double* theta);

   private:
    const PoseHistory& h_;
    int64_t base_;
    size_t k_;  // first pose with utime > t
    double next_dt_;
    void set_next();
  };

 private:
  Pose2D initial_;
  size_t max_poses_;
  double max_extra_s_;
  std::deque<Pose2D> poses_;
  void interpolate(size_t k, double t_rel_s, int64_t base, double* x, double* y, double* th) const;
};

}  // namespace tiltmap::sync
