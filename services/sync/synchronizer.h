// The process layer of sync: LCM messages in, POINTS and the sweep's PTU commands out.  The
// geometry lives in the library (scan_converter.h); this class only validates input, keeps the
// histories, decides when a scan can be placed, and runs sweeps (docs/design.md §4).
#pragma once
#include <cstdint>
#include <deque>
#include <map>
#include <string>
#include <vector>

#include <lcm/lcm-cpp.hpp>
#include <tiltmap_lcm/error_t.hpp>
#include <tiltmap_lcm/laser_scan_t.hpp>
#include <tiltmap_lcm/pose2d_t.hpp>
#include <tiltmap_lcm/ptu_command_t.hpp>
#include <tiltmap_lcm/ptu_motion_t.hpp>
#include <tiltmap_lcm/ptu_state_t.hpp>
#include <tiltmap_lcm/sweep_request_t.hpp>

#include "scan_converter.h"
#include "tiltmap/config.h"
#include "tiltmap/seq_gaps.h"
#include "tiltmap/service.h"

namespace tiltmap::sync {

struct SyncOptions {
  MountGeometry mount;
  ConverterOptions converter;
  Pose2D initial_pose;
  double wait_timeout_s = 0.5;       // a scan waits this long (bus time) for a PTU_MOTION
  size_t max_queued_scans = 16;
  double command_timeout_s = 0.5;    // a PTU_COMMAND without PTU_MOTION/ERRORS stops blocking
  double max_time_skew_s = 2.0;      // a message's times may differ from its utime this much
  // sweeps
  double pan_init = 0, tilt_init = -45 * M_PI / 180, tilt_end = 15 * M_PI / 180,
         tilt_inc = 0.5 * M_PI / 180;                                   // rad
  double goto_speed = 30 * M_PI / 180;                                  // rad/s
  double position_tolerance = 0.2 * M_PI / 180;                         // rad
  double goto_timeout_s = 30, state_timeout_s = 2, laser_timeout_s = 1.5, start_timeout_s = 3;
  // The request under way is written here (empty: nowhere), so that a sync killed mid-sweep and
  // restarted can say FAILED for it instead of leaving its client waiting.
  std::string sweep_state_file;
  std::map<std::string, std::string> channels;
  static SyncOptions from_config(const Config& c);
  const std::string& ch(const std::string& name) const { return channels.at(name); }
};

class Synchronizer {
 public:
  Synchronizer(Service& svc, const SyncOptions& opt);
  void subscribe();
  // After a restart: FAILED, with the reason, for the request a previous run left under way.
  void report_lost_sweep();
  void on_tick(int64_t wall_now);

  // Handlers (public for the tests that drive the class without a bus).
  void on_scan(const tiltmap_lcm::laser_scan_t& m);
  void on_motion(const tiltmap_lcm::ptu_motion_t& m);
  void on_state(const tiltmap_lcm::ptu_state_t& m);
  void on_pose(const tiltmap_lcm::pose2d_t& m);
  void on_command(const tiltmap_lcm::ptu_command_t& m);
  void on_error(const tiltmap_lcm::error_t& m);
  void on_sweep_request(const tiltmap_lcm::sweep_request_t& m);

 private:
  void remember_sweep(bool ended);
  int64_t remembered_request_ = -1, remembered_sweep_ = -1;
  struct QueuedScan {
    tiltmap_lcm::laser_scan_t msg;
    int64_t end_utime;
    int64_t arrival_wall;
    bool waited;
  };
  struct SweepWindow {
    int64_t sweep_id, t0, end;
  };
  enum class SweepState { kIdle, kMovingToStart, kSweeping };

  Service& svc_;
  SyncOptions opt_;
  ScanConverter converter_;
  AxisHistory pan_, tilt_;
  PoseHistory poses_;
  PointBuffer buf_;
  std::deque<QueuedScan> queue_;
  std::map<int64_t, int64_t> pending_;   // PTU_COMMAND request_id -> its utime
  int64_t bus_time_ = 0;                 // newest utime seen (the data path's clock)
  int64_t last_scan_start_ = INT64_MIN, last_pose_utime_ = INT64_MIN;
  SeqGaps scan_seq_gaps_;  // LASER_SCAN seq numbers that never came
  int64_t last_t0_[3] = {INT64_MIN, INT64_MIN, INT64_MIN};
  std::vector<double> latencies_us_;
  size_t latency_k_ = 0;

  // Sweep state (control path: wall clock allowed).
  SweepState sweep_state_ = SweepState::kIdle;
  tiltmap_lcm::sweep_request_t request_;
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
  int64_t last_tick_wall_ = 0;                      // wall time of the last tick (stall detection)
  static constexpr int64_t kStallUs = 500000;       // a tick comes every 50 ms: a gap this long is a stall
  tiltmap_lcm::ptu_state_t last_state_;
  bool have_state_ = false;
  double scan_period_s_ = 0;

  void process_queue();
  bool blocked(const QueuedScan& q) const;
  void place(const QueuedScan& q);
  bool expire_pending();
  void record_latency(double us);
  int64_t sweep_id_for(int64_t start, int64_t end) const;
  int64_t send_move(int8_t axes, double pan, double tilt, double speed);
  void start_pan(int64_t wall_now);
  void sweep_scan_placed(int64_t start, int64_t end);
  void publish_status(int8_t state, const std::string& message = "");
  void fail_sweep(const std::string& why);
  void finish_pan(int64_t wall_now);
};

}  // namespace tiltmap::sync
