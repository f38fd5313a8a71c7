// Scan placement by time: laser scans wait here until the PTU moves and robot poses that cover
// them are known, then leave in their order with their points (docs/design.md §4).  The queue
// keeps the histories it places them with (the moves per axis, the rest position, the poses) and
// checks every input before it goes into them.
//
// A scan is placed at once, unless a PTU_COMMAND was seen before the scan ended and neither its
// PTU_MOTION nor a refusal has come: that command may start a move inside the scan.  A command
// unanswered for command_timeout_s of bus time stops blocking (commands_unanswered).  A scan
// still blocked wait_timeout_s of bus time after its end is placed with the moves known
// (scans_wait_timeout), or dropped when the PTU's position was never known (scans_unplaced).
// Bus time is the newest utime of the messages: no wall clock, so a replay is deterministic.
//
// No bus here: counters go to a callback, the scans placed to another, and log lines to the log.
#pragma once
#include <cstddef>
#include <cstdint>
#include <deque>
#include <functional>
#include <map>
#include <string>

#include "inputs.h"
#include "scan_converter.h"

namespace tiltmap::sync {

struct ScanQueueOptions {
  double wait_timeout_s = 0.5;     // a scan waits this long (bus time) for a PTU_MOTION
  size_t max_queued_scans = 16;    // beyond: the oldest waiting scan is dropped
  double command_timeout_s = 0.5;  // a PTU_COMMAND without PTU_MOTION/ERRORS stops blocking
  double max_time_skew_s = 2.0;    // a message's times may differ from its utime this much
};

// A scan leaving the queue, placed: valid only during the callback.
struct PlacedScan {
  const LaserScan& scan;
  int64_t end_utime;          // its start + one period
  int64_t arrival;            // as add_scan was given it
  const PointBuffer& points;  // its world points (the counters of dropped readings are counted)
};

class ScanQueue {
 public:
  // count(counter, n): add n to a counter (the process's heartbeat).
  using Count = std::function<void(const std::string& counter, int64_t n)>;
  using Placed = std::function<void(const PlacedScan&)>;

  ScanQueue(const MountGeometry& mount, const ConverterOptions& converter, const Pose2D& initial_pose,
            const ScanQueueOptions& options, Count count, Placed placed);

  // The inputs.  One that is malformed, not finite or out of time order is counted (rejected_*),
  // logged and refused (false / nullptr), and changes nothing.  None of them places a scan:
  // release() does, and the process calls it when a scan may have become placeable.
  // `arrival`: any stamp the caller wants back with the placed scan (the process: its latency clock).
  bool add_scan(LaserScan scan, int64_t arrival);
  // The move as recorded (valid until the next add_motion), or nullptr when refused.
  const AxisMove* add_motion(const PtuMotion& m);
  bool add_state(const PtuState& s);
  bool add_pose(const Pose2D& p);
  void add_command(const PtuCommand& c);
  // A PTU_COMMAND refused on ERRORS: scans no longer wait for its PTU_MOTION.
  void command_refused(int64_t request_id);

  // Places the scans at the head of the queue that can be placed, oldest first, and drops those
  // that never can; stops at the first that must wait.  Bus time alone can release a scan (its
  // wait timing out), so the process also calls this on its tick.
  void release();

  bool empty() const { return queue_.empty(); }
  size_t size() const { return queue_.size(); }
  int64_t bus_time() const { return bus_time_; }  // the newest utime seen
  size_t pending_commands() const { return pending_.size(); }

 private:
  struct QueuedScan {
    LaserScan scan;
    int64_t end_utime;
    int64_t arrival;
    bool waited;
  };

  ScanQueueOptions opt_;
  Count count_;
  Placed placed_;
  ScanConverter converter_;
  AxisHistory pan_, tilt_;
  PoseHistory poses_;
  PointBuffer buf_;
  std::deque<QueuedScan> queue_;
  std::map<int64_t, int64_t> pending_;  // PTU_COMMAND request_id -> its utime
  int64_t bus_time_ = 0;                // newest utime seen (the data path's clock)
  int64_t last_scan_start_ = INT64_MIN, last_pose_utime_ = INT64_MIN;
  int64_t last_t0_[3] = {INT64_MIN, INT64_MIN, INT64_MIN};  // per axis (1 pan, 2 tilt)
  PtuState last_state_;
  bool have_state_ = false;

  void reject(const std::string& counter, const std::string& why);
  bool blocked(const QueuedScan& q) const;
  void place(const QueuedScan& q);
  bool expire_pending();
};

}  // namespace tiltmap::sync
