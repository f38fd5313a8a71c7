// The process around the scan queue and the sweep controller: LCM messages in, copied into their
// plain inputs in the order their rules need; POINTS, PTU commands and sweep statuses out; the
// heartbeat's counters (the scans that came, those lost on the bus, the POINTS out, the latency).
// What a scan's placement and a sweep's course are is decided in scan_queue.h and
// sweep_controller.h, not here.
#pragma once
#include <cstddef>
#include <cstdint>
#include <tiltmap_lcm/error_t.hpp>
#include <tiltmap_lcm/laser_scan_t.hpp>
#include <tiltmap_lcm/pose2d_t.hpp>
#include <tiltmap_lcm/ptu_command_t.hpp>
#include <tiltmap_lcm/ptu_motion_t.hpp>
#include <tiltmap_lcm/ptu_state_t.hpp>
#include <tiltmap_lcm/sweep_request_t.hpp>
#include <vector>

#include "scan_queue.h"
#include "sweep_controller.h"
#include "sync_options.h"
#include "tiltmap/seq_gaps.h"
#include "tiltmap/service.h"

namespace tiltmap::sync {

class SyncProcess {
 public:
  SyncProcess(Service& svc, const SyncOptions& opt);
  void subscribe();
  // After a restart: FAILED, with the reason, for the request a previous run left under way.
  void report_lost_sweep() { sweep_.report_lost_sweep(); }
  void on_tick(int64_t wall_now);

  void on_scan(const tiltmap_lcm::laser_scan_t& m);
  void on_motion(const tiltmap_lcm::ptu_motion_t& m);
  void on_state(const tiltmap_lcm::ptu_state_t& m);
  void on_pose(const tiltmap_lcm::pose2d_t& m);
  void on_command(const tiltmap_lcm::ptu_command_t& m);
  void on_error(const tiltmap_lcm::error_t& m);
  void on_sweep_request(const tiltmap_lcm::sweep_request_t& m);

 private:
  Service& svc_;
  SyncOptions opt_;
  ScanQueue queue_;
  SweepController sweep_;
  SeqGaps scan_seq_gaps_;  // LASER_SCAN seq numbers that never came
  std::vector<double> latencies_us_;
  size_t latency_k_ = 0;

  void publish_points(const PlacedScan& p);
  void send_move(const PtuMove& move);
  void publish_status(const SweepStatus& status);
  void record_latency(double us);
};

}  // namespace tiltmap::sync
