#include "sync_options.h"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdint>

namespace tiltmap::sync {
namespace {

constexpr double kDeg = M_PI / 180;

}  // namespace

SyncOptions SyncOptions::from_config(const Config& c) {
  SyncOptions o;
  // docs/design.md §7 names (mm, deg), then sync's own.
  o.mount.h0 = c.get_double("robot_laser_height", 1000.0) * 1e-3;
  o.mount.back = c.get_double("sync.tilt_axis_to_scan_centre_back", 50.0) * 1e-3;
  o.mount.up = c.get_double("sync.tilt_axis_to_scan_centre_up", 100.0) * 1e-3;
  o.mount.upside_down = c.get_bool("sync.laser_upside_down", false);
  o.initial_pose.x = c.get_double("robot_pos_x", 0.0) * 1e-3;
  o.initial_pose.y = c.get_double("robot_pos_y", 0.0) * 1e-3;
  o.initial_pose.theta = c.get_double("robot_angle", 0.0) * kDeg;
  const int64_t alg = c.get_int("sync.algorithm", 3);
  if (alg < 1 || alg > 3) throw ConfigError("config: sync.algorithm must be 1, 2 or 3");
  o.converter.algorithm = static_cast<Algorithm>(alg);
  o.converter.min_range_m = c.get_double("sync.min_range", 20.0) * 1e-3;
  o.converter.max_range_m = c.get_double("sync.max_range", 5600.0) * 1e-3;
  o.converter.origin_tolerance_m = c.get_double("sync.origin_tolerance", 1.0) * 1e-3;
  // `--calibration FILE` (docs/calibration.md): read and checked whole here, before anything
  // starts; a bad file throws, and sync exits with the reason.
  const std::string calibration = c.get_string("calibration", "");
  if (!calibration.empty()) o.converter.calibration = load_calibration(calibration);
  o.queue.wait_timeout_s = c.get_double("sync.wait_timeout_s", 0.5);
  o.queue.max_queued_scans = static_cast<size_t>(std::max<int64_t>(1, c.get_int("sync.max_queued_scans", 16)));
  o.queue.command_timeout_s = c.get_double("sync.command_timeout_s", 0.5);
  o.queue.max_time_skew_s = c.get_double("sync.max_time_skew_s", 2.0);
  o.sweep.pan_init = c.get_double("pan_init_angle", 0.0) * kDeg;
  o.tilt_init = c.get_double("tilt_init_angle", -45.0) * kDeg;
  o.tilt_end = c.get_double("tilt_end_angle", 15.0) * kDeg;
  o.tilt_inc = c.get_double("tilt_inc_angle", 0.5) * kDeg;
  o.sweep.goto_speed = c.get_double("sync.goto_speed", 30.0) * kDeg;
  o.sweep.position_tolerance = c.get_double("sync.position_tolerance", 0.2) * kDeg;
  o.sweep.goto_timeout_s = c.get_double("sync.goto_timeout_s", 30.0);
  o.sweep.state_timeout_s = c.get_double("sync.state_timeout_s", 2.0);
  o.sweep.laser_timeout_s = c.get_double("sync.laser_timeout_s", 1.5);
  o.sweep.start_timeout_s = c.get_double("sync.start_timeout_s", 3.0);
  o.sweep.sweep_state_file = c.get_string("sync.sweep_state_file", "");
  for (const char* name : {"LASER_SCAN", "PTU_MOTION", "PTU_STATE", "PTU_COMMAND", "ROBOT_POSE", "SWEEP_REQUEST",
                           "SWEEP_STATUS", "POINTS", "ERRORS"}) {
    std::string key = name;
    std::transform(key.begin(), key.end(), key.begin(), ::tolower);
    o.channels[name] = c.get_string("channels." + key, name);
  }
  return o;
}

}  // namespace tiltmap::sync
