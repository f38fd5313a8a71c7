// The messages sync reads, as plain structs with the fields its parts use.  The scan queue and
// the sweep controller take these, so they know nothing of LCM; the process (sync_process.cc)
// copies each message it receives into one.  ROBOT_POSE becomes a Pose2D (pose_history.h).
#pragma once
#include <cstdint>
#include <string>
#include <vector>

namespace tiltmap::sync {

// The PTU's axes: ptu_command_t's bits AXIS_PAN and AXIS_TILT (a ptu_motion_t's axis is one).
constexpr int kAxisPan = 1;
constexpr int kAxisTilt = 2;

// LASER_SCAN: one revolution of the URG-04LX, raw (ranges in mm, below 20 the error codes).
struct LaserScan {
  int64_t utime = 0;        // host time of publication
  int64_t seq = 0;          // the driver's scan counter
  int64_t start_utime = 0;  // host time of step 0
  float period_s = 0;       // one revolution (s), measured from the stream
  int first_step = 0, last_step = 0, cluster = 0;
  int32_t nranges = 0;  // as the message says (checked against ranges_mm)
  std::vector<int32_t> ranges_mm;
};

// PTU_MOTION: one move of one axis, started at t0 (the SI fields).
struct PtuMotion {
  int64_t utime = 0;
  int64_t seq = 0;         // the driver's motion counter
  int64_t request_id = 0;  // the PTU_COMMAND that caused it (0: the driver's own)
  int axis = 0;            // kAxisPan or kAxisTilt (anything else is refused)
  int64_t t0_utime = 0;
  double from_rad = 0, to_rad = 0, speed_rad_s = 0, base_speed_rad_s = 0, accel_rad_s2 = 0, start_speed_rad_s = 0;
};

// PTU_STATE: what the PTU driver last read from the unit.
struct PtuState {
  int64_t utime = 0;
  bool connected = false;
  bool moving = false;  // the driver's belief: a commanded move has not finished
  int32_t pan_steps = 0, tilt_steps = 0, pan_target_steps = 0, tilt_target_steps = 0;
  double pan_rad = 0, tilt_rad = 0;
};

// PTU_COMMAND, anyone's: only whether it can start or change a move matters here.
struct PtuCommand {
  enum class Kind { kMove, kSetSpeed, kOther };  // kMove: MOVE_ABSOLUTE, MOVE_RELATIVE or HALT
  int64_t utime = 0;
  int64_t request_id = 0;
  Kind kind = Kind::kOther;
};

// SWEEP_REQUEST: tilt from tilt_init to tilt_end at one laser revolution per tilt_inc, once per pan.
struct SweepRequest {
  int64_t request_id = 0;
  std::string sender;
  std::vector<double> pans_rad;  // empty: the configured pan_init_angle
  double tilt_init_rad = 0, tilt_end_rad = 0, tilt_inc_rad = 0;
};

}  // namespace tiltmap::sync
