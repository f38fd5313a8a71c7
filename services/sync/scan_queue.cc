#include "scan_queue.h"

#include <algorithm>
#include <cmath>
#include <initializer_list>
#include <sstream>
#include <utility>

#include "tiltmap/log.h"

namespace tiltmap::sync {
namespace {

bool finite(std::initializer_list<double> v) {
  for (double x : v)
    if (!std::isfinite(x)) return false;
  return true;
}

}  // namespace

ScanQueue::ScanQueue(const MountGeometry& mount, const ConverterOptions& converter, const Pose2D& initial_pose,
                     const ScanQueueOptions& options, Count count, Placed placed)
    : opt_(options),
      count_(std::move(count)),
      placed_(std::move(placed)),
      converter_(mount, converter),
      poses_(initial_pose) {}

// Counted under `counter` and logged (rate-limited by log_once), as Service::reject does.
void ScanQueue::reject(const std::string& counter, const std::string& why) {
  count_(counter, 1);
  log_once(counter, why);
}

bool ScanQueue::add_scan(LaserScan m, int64_t arrival) {
  std::ostringstream why;
  const int cluster = m.cluster;
  const int expected = cluster >= 1 ? (m.last_step - m.first_step + cluster) / cluster : -1;
  if (m.nranges <= 0 || m.nranges > 1024 || static_cast<size_t>(m.nranges) != m.ranges_mm.size() || cluster < 1 ||
      cluster > 99 || m.first_step < 0 || m.last_step > 1023 || m.last_step < m.first_step || m.nranges != expected) {
    why << "scan " << m.seq << ": malformed length (nranges " << m.nranges << ", steps " << m.first_step << ".."
        << m.last_step << ", cluster " << cluster << ")";
    reject("rejected_length", why.str());
    return false;
  }
  if (!std::isfinite(m.period_s) || m.period_s < 0.05 || m.period_s > 0.5) {
    why << "scan " << m.seq << ": scan_period_s " << m.period_s << " outside 0.05..0.5";
    reject("rejected_period", why.str());
    return false;
  }
  const double skew = std::fabs(static_cast<double>(m.utime - m.start_utime)) * 1e-6;
  if (skew > opt_.max_time_skew_s) {
    why << "scan " << m.seq << ": scan_start_utime " << m.start_utime << " is " << skew << " s from its utime";
    reject("rejected_time_jump", why.str());
    return false;
  }
  if (m.start_utime <= last_scan_start_) {
    why << "scan " << m.seq << ": starts at " << m.start_utime << ", not after the previous " << last_scan_start_;
    reject("rejected_time_backwards", why.str());
    return false;
  }
  last_scan_start_ = m.start_utime;
  bus_time_ = std::max(bus_time_, m.utime);
  if (queue_.size() >= opt_.max_queued_scans) {
    queue_.pop_front();
    count_("scans_queue_overflow", 1);
    log_once("scans_queue_overflow", "scan queue full: dropped the oldest waiting scan");
  }
  const int64_t end = m.start_utime + static_cast<int64_t>(m.period_s * 1e6);
  queue_.push_back(QueuedScan{std::move(m), end, arrival, false});
  return true;
}

const AxisMove* ScanQueue::add_motion(const PtuMotion& m) {
  std::ostringstream why;
  why << "PTU_MOTION " << m.seq << " (request " << m.request_id << "): ";
  if (m.axis != kAxisPan && m.axis != kAxisTilt) {
    why << "axis " << m.axis << " is neither pan nor tilt";
    reject("rejected_axis", why.str());
    return nullptr;
  }
  if (!finite({m.from_rad, m.to_rad, m.speed_rad_s, m.base_speed_rad_s, m.accel_rad_s2, m.start_speed_rad_s})) {
    why << "a non-finite number";
    reject("rejected_nan", why.str());
    return nullptr;
  }
  if (!(m.speed_rad_s > 0) || m.base_speed_rad_s < 0) {
    why << "speed " << m.speed_rad_s << " rad/s, base " << m.base_speed_rad_s << ": must be > 0, >= 0";
    reject("rejected_speed", why.str());
    return nullptr;
  }
  if (m.speed_rad_s > m.base_speed_rad_s && !(m.accel_rad_s2 > 0)) {
    why << "acceleration " << m.accel_rad_s2 << " rad/s^2 must be > 0";
    reject("rejected_accel", why.str());
    return nullptr;
  }
  if (std::fabs(static_cast<double>(m.t0_utime - m.utime)) * 1e-6 > opt_.max_time_skew_s) {
    why << "t0 " << m.t0_utime << " is far from its utime " << m.utime;
    reject("rejected_time_jump", why.str());
    return nullptr;
  }
  if (m.t0_utime < last_t0_[m.axis]) {
    why << "t0 " << m.t0_utime << " before the previous move's " << last_t0_[m.axis];
    reject("rejected_time_backwards", why.str());
    return nullptr;
  }
  last_t0_[m.axis] = m.t0_utime;
  bus_time_ = std::max(bus_time_, m.utime);
  MoveParams p{m.from_rad, m.to_rad, m.speed_rad_s, m.base_speed_rad_s, m.accel_rad_s2, m.start_speed_rad_s};
  AxisHistory& axis = m.axis == kAxisPan ? pan_ : tilt_;
  axis.add_move(AxisMove{m.t0_utime, m.request_id, TiltProfile(p)});
  count_("motions_in", 1);
  if (m.request_id != 0) pending_.erase(m.request_id);
  return axis.last();
}

bool ScanQueue::add_state(const PtuState& m) {
  if (!finite({m.pan_rad, m.tilt_rad})) {
    reject("rejected_nan", "PTU_STATE: non-finite pan/tilt");
    return false;
  }
  bus_time_ = std::max(bus_time_, m.utime);
  if (!m.connected) {
    count_("ptu_disconnected_states", 1);
  } else {
    // The position at rest before any announced move.
    if (pan_.empty()) pan_.set_rest_position(m.pan_rad);
    if (tilt_.empty()) tilt_.set_rest_position(m.tilt_rad);
  }
  last_state_ = m;
  have_state_ = true;
  return true;
}

bool ScanQueue::add_pose(const Pose2D& m) {
  if (!finite({m.x, m.y, m.theta, m.vx, m.vy, m.omega})) {
    reject("rejected_nan", "ROBOT_POSE at " + std::to_string(m.utime) + ": non-finite value");
    return false;
  }
  if (m.utime < last_pose_utime_) {
    reject("rejected_time_backwards", "ROBOT_POSE at " + std::to_string(m.utime) + ": before the previous one " +
                                          std::to_string(last_pose_utime_));
    return false;
  }
  last_pose_utime_ = m.utime;
  poses_.add(m);
  return true;
}

void ScanQueue::add_command(const PtuCommand& m) {
  // Anyone's move (ours too) will be announced on PTU_MOTION: scans after it wait for that.
  const bool moves = m.kind == PtuCommand::Kind::kMove;
  const bool respeed = m.kind == PtuCommand::Kind::kSetSpeed &&
                       (pan_.moving_during(m.utime, m.utime) || tilt_.moving_during(m.utime, m.utime));
  if ((moves || respeed) && m.request_id != 0) {
    pending_[m.request_id] = m.utime;
    bus_time_ = std::max(bus_time_, m.utime);
  }
}

void ScanQueue::command_refused(int64_t request_id) { pending_.erase(request_id); }

bool ScanQueue::blocked(const QueuedScan& q) const {
  if (!pan_.known() || !tilt_.known()) return true;
  // A command seen before the scan ended may start a move inside it: wait for its PTU_MOTION.
  for (auto& [id, t] : pending_)
    if (t <= q.end_utime) return true;
  return false;
}

void ScanQueue::release() {
  const bool expired = expire_pending();
  while (!queue_.empty()) {
    QueuedScan& q = queue_.front();
    if (!blocked(q)) {
      if (q.waited && expired) {
        // Released because the command it waited for was never answered.
        count_("scans_wait_timeout", 1);
        log_once("scans_wait_timeout",
                 "scan " + std::to_string(q.scan.seq) +
                     ": no PTU_MOTION for a pending PTU_COMMAND in time; placed with the moves known");
      }
      place(q);
      queue_.pop_front();
      continue;
    }
    // Waiting too long (in bus time): place it with what is known, or drop it.
    if (bus_time_ - q.end_utime > static_cast<int64_t>(opt_.wait_timeout_s * 1e6)) {
      if (pan_.known() && tilt_.known()) {
        count_("scans_wait_timeout", 1);
        log_once("scans_wait_timeout",
                 "scan " + std::to_string(q.scan.seq) +
                     ": no PTU_MOTION for a pending PTU_COMMAND in time; placed with the moves known");
        place(q);
      } else {
        count_("scans_unplaced", 1);
        log_once("scans_unplaced", "scan " + std::to_string(q.scan.seq) +
                                       ": dropped, the PTU's position is unknown (no PTU_STATE or PTU_MOTION yet)");
      }
      queue_.pop_front();
      continue;
    }
    q.waited = true;
    break;
  }
}

bool ScanQueue::expire_pending() {
  bool any = false;
  for (auto it = pending_.begin(); it != pending_.end();) {
    // in double: a hostile utime near INT64_MAX must not overflow the difference
    if (static_cast<double>(bus_time_) - static_cast<double>(it->second) > opt_.command_timeout_s * 1e6) {
      count_("commands_unanswered", 1);
      log_once("commands_unanswered",
               "PTU_COMMAND " + std::to_string(it->first) + ": neither PTU_MOTION nor ERRORS in time");
      it = pending_.erase(it);
      any = true;
    } else {
      ++it;
    }
  }
  return any;
}

void ScanQueue::place(const QueuedScan& q) {
  const LaserScan& m = q.scan;
  ScanData scan;
  scan.start_utime = m.start_utime;
  scan.timing = ScanTiming{m.period_s, m.first_step, m.cluster};
  scan.ranges_mm = m.ranges_mm.data();
  scan.n = m.nranges;
  // An axis seen moving with no move announced (sync started mid-move, or a PTU_MOTION lost):
  // where it pointed is unknown, so the scan is not placed rather than placed wrong.
  const bool pan_moving = last_state_.moving && last_state_.pan_steps != last_state_.pan_target_steps;
  const bool tilt_moving = last_state_.moving && last_state_.tilt_steps != last_state_.tilt_target_steps;
  if (have_state_ && ((pan_.empty() && pan_moving) || (tilt_.empty() && tilt_moving))) {
    count_("scans_unplaced_moving", 1);
    log_once("scans_unplaced_moving",
             "scan " + std::to_string(m.seq) + ": the PTU is moving and no PTU_MOTION is known for it; not placed");
    return;
  }
  const ConvertStatus st = converter_.convert(scan, pan_, tilt_, poses_, &buf_);
  if (st == ConvertStatus::kMoving) {
    count_("scans_moving_skipped", 1);  // algorithm 1 only
    return;
  }
  if (st != ConvertStatus::kOk) {
    count_("scans_unplaced", 1);
    return;
  }
  for (int c = 0; c < 20; ++c)
    if (buf_.dropped_code[c]) count_("dropped_code_" + std::to_string(c), buf_.dropped_code[c]);
  if (buf_.dropped_invalid) count_("dropped_invalid", buf_.dropped_invalid);
  if (buf_.dropped_far) count_("dropped_far", buf_.dropped_far);
  placed_(PlacedScan{m, q.end_utime, q.arrival, buf_});
}

}  // namespace tiltmap::sync
