// The sweeps (docs/design.md §4): a request moves the PTU to the start of each of its pans (pan and
// tilt at goto_speed), waits until a PTU state says it is there and the laser runs, then tilts
// alone to the end at v = tilt_inc · f (f measured from the scan stream).  The POINTS of the scans
// inside that move carry the sweep's id; every state change and every scan placed in the move is
// reported, and the request ends DONE, or FAILED with the reason (the PTU refusing a command, no
// PTU state, the laser silent, the start or the move taking too long).
//
// The control path: judged by the wall clock (a callback), unlike the scan queue.  No bus here:
// the PTU commands and the statuses go out through callbacks, counters to another, log lines to
// the log.  The request under way is also kept in a state file (when configured), so that a sync
// restarted mid-sweep can say FAILED for it instead of leaving its client waiting.
#pragma once
#include <cmath>
#include <cstdint>
#include <deque>
#include <functional>
#include <string>
#include <vector>

#include "axis_history.h"
#include "inputs.h"

namespace tiltmap::sync {

struct SweepOptions {
  double pan_init = 0;                           // rad, a request without pans
  double goto_speed = 30 * M_PI / 180;           // rad/s
  double position_tolerance = 0.2 * M_PI / 180;  // rad, "at the start"
  double goto_timeout_s = 30, state_timeout_s = 2, laser_timeout_s = 1.5, start_timeout_s = 3;
  std::string sweep_state_file;  // the request under way is written here (empty: nowhere)
  int64_t command_id_base = 0;   // our PTU_COMMANDs' request ids: this + 1, + 2, ...
};

// The states of a sweep_status_t (same values).
enum class SweepPhase : int8_t { kIdle = 0, kMovingToStart = 1, kSweeping = 2, kDone = 3, kFailed = 4 };

// A PTU_COMMAND MOVE_ABSOLUTE of the axes given (pan and/or tilt bits, inputs.h).
struct PtuMove {
  int64_t utime = 0;  // wall clock
  int64_t request_id = 0;
  int axes = 0;
  double pan = 0, tilt = 0;                          // rad
  double pan_speed_rad_s = 0, tilt_speed_rad_s = 0;  // 0 for an axis not moved
};

// A SWEEP_STATUS.
struct SweepStatus {
  int64_t utime = 0;  // wall clock
  int64_t request_id = 0;
  int64_t sweep_id = -1;
  SweepPhase state = SweepPhase::kIdle;
  int32_t pan_index = 0, npans = 0;
  float progress = 0;   // 0..1 over the whole request
  int32_t scans = 0;    // scans placed so far in this request
  std::string message;  // the reason, when FAILED
};

class SweepController {
 public:
  struct Callbacks {
    std::function<void(const PtuMove&)> send_move;
    std::function<void(const SweepStatus&)> publish_status;
    std::function<void(const std::string& counter, int64_t n)> count;
    std::function<int64_t()> wall_clock;  // µs
  };
  SweepController(const SweepOptions& options, Callbacks callbacks);

  // A SWEEP_REQUEST: started, or refused with a FAILED status (rejected_sweep; busy, or a pan or
  // tilt that is not a finite number, tilt_inc outside (0, 10] degrees, tilt_init == tilt_end).
  // The request under way sent again is ignored (a client repeating itself over UDP).
  void on_request(const SweepRequest& m);
  // What the process saw on the bus (accepted by the scan queue): a scan with its period, a PTU
  // state, a move as recorded, a refusal on ERRORS.
  void on_scan(double period_s);
  void on_state(const PtuState& s);
  void on_motion(int axis, const AxisMove& move);
  void on_error(int64_t request_id, const std::string& source, const std::string& reason);
  // A scan placed (after its POINTS went out), stamped with sweep_id (−1: outside every sweep)
  // and ending at end_utime: the progress, and the end of the pan once a scan reaches the move's end.
  void scan_placed(int64_t sweep_id, int64_t end_utime);

  // The sweep id for a scan over [start, end]: the newest sweep whose move overlaps it, else −1.
  int64_t sweep_id_for(int64_t start_utime, int64_t end_utime) const;

  // The tick, in two halves around the scan queue's release: first the time this process did not
  // run is taken off the device timeouts, then the timeouts are judged.
  void note_tick(int64_t now);
  void check_timeouts(int64_t now);

  // After a restart: FAILED, with the reason, for the request a previous run left under way.
  void report_lost_sweep();

  SweepPhase phase() const { return state_; }
  int64_t last_state_wall() const { return last_state_wall_; }

 private:
  struct SweepWindow {
    int64_t sweep_id, t0, end;
  };

  SweepOptions opt_;
  Callbacks cb_;
  SweepPhase state_ = SweepPhase::kIdle;  // kIdle, kMovingToStart or kSweeping
  SweepRequest request_;
  std::vector<double> pans_;
  int pan_index_ = 0;
  int64_t sweep_counter_ = 0, sweep_id_ = -1, command_counter_ = 0;
  int64_t goto_request_ = 0, sweep_request_cmd_ = 0;
  int64_t phase_wall_ = 0, goto_wall_ = 0;
  int64_t sweep_t0_ = 0, sweep_end_ = 0;
  bool sweep_motion_known_ = false;
  int32_t request_scans_ = 0;
  float progress_ = 0;
  std::deque<SweepWindow> windows_;
  int64_t last_state_wall_ = 0, last_scan_wall_ = 0;
  int64_t last_tick_wall_ = 0;                 // wall time of the last tick (stall detection)
  static constexpr int64_t kStallUs = 500000;  // a tick comes every 50 ms: a gap this long is a stall
  PtuState last_state_;
  bool have_state_ = false;
  double scan_period_s_ = 0;
  int64_t remembered_request_ = -1, remembered_sweep_ = -1;

  int64_t send_move(int axes, double pan, double tilt, double speed);
  void start_pan(int64_t wall_now);
  void publish_status(SweepPhase state, const std::string& message = "");
  void remember_sweep(bool ended);
  void fail_sweep(const std::string& why);
  void finish_pan(int64_t wall_now);
};

}  // namespace tiltmap::sync
