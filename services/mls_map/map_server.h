// The map server process around MlsGrid: POINTS in (queued, bounded), snapshots and sections out,
// requests and loads answered, checkpoints written and restored.  Only bus and file I/O here; the
// map's rules are in mls_grid.
#pragma once
#include <cstdint>
#include <deque>
#include <lcm/lcm-cpp.hpp>
#include <memory>
#include <string>
#include <tiltmap_lcm/mls_request_t.hpp>
#include <tiltmap_lcm/mls_snapshot_t.hpp>
#include <tiltmap_lcm/point_cloud_t.hpp>
#include <tiltmap_lcm/sweep_status_t.hpp>

#include "checkpoint.h"
#include "mls_grid.h"
#include "tiltmap/config.h"
#include "tiltmap/seq_gaps.h"
#include "tiltmap/service.h"

namespace tiltmap::mls {

// Grid options from the TOML keys (docs/design.md §7 names, mm where §7 says mm).
Options options_from_config(const Config& config);
std::string default_checkpoint_dir();

class MapServer {
 public:
  MapServer(Service& service, const Config& config);

  // Restores the newest valid checkpoint (if enabled); returns false when none.
  bool restore();
  // One pass of the loop: drain the socket into the queue, insert queued scans, periodic work.
  void tick(int64_t now_utime);
  // Final checkpoint on the way out.
  void shutdown();

  // Validates and inserts one POINTS message (also used by --replay).
  void insert_cloud(const tiltmap_lcm::point_cloud_t& cloud);
  MlsGrid& grid() { return grid_; }

 private:
  Service& svc_;
  Options options_;
  MlsGrid grid_;
  std::unique_ptr<CheckpointDir> checkpoints_;
  std::string ch_points_, ch_status_, ch_request_, ch_load_, ch_snapshot_, ch_section_, ch_errors_;
  double snapshot_period_s_, checkpoint_period_s_;
  size_t queue_max_;
  std::deque<tiltmap_lcm::point_cloud_t> queue_;
  bool changed_since_snapshot_ = false, changed_since_checkpoint_ = false;
  int64_t last_snapshot_wall_ = 0, last_checkpoint_wall_ = 0;
  int64_t snapshot_seq_ = 0, last_sweep_id_ = -1, points_inserted_ = 0, last_data_utime_ = 0;
  SeqGaps seq_gaps_;                 // per POINTS source: scans that never came
  std::deque<int64_t> sweeps_done_;  // sweep DONE statuses waiting for their points to be in

  void on_points(const lcm::ReceiveBuffer* rbuf, const std::string& channel, tiltmap_lcm::point_cloud_t* msg);
  void note_scan_seq(const std::string& source, int64_t seq);
  void on_status(const lcm::ReceiveBuffer* rbuf, const std::string& channel, const tiltmap_lcm::sweep_status_t* msg);
  void on_request(const lcm::ReceiveBuffer* rbuf, const std::string& channel, const tiltmap_lcm::mls_request_t* msg);
  void on_load(const lcm::ReceiveBuffer* rbuf, const std::string& channel, const tiltmap_lcm::mls_snapshot_t* msg);
  void drain_queue();
  void publish_snapshot(int64_t request_id, const struct CellRegion* region);
  void answer_section(const tiltmap_lcm::mls_request_t& req);
  void refuse(int64_t request_id, const std::string& channel, int code, const std::string& reason);
  bool write_checkpoint(std::string* error = nullptr);
  void update_gauges();
};

}  // namespace tiltmap::mls
