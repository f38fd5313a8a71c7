#include "synchronizer.h"

#include <algorithm>
#include <chrono>
#include <cctype>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <sstream>

#include <unistd.h>

#include <tiltmap_lcm/point_cloud_t.hpp>
#include <tiltmap_lcm/sweep_status_t.hpp>

#include "tiltmap/atomic_file.h"

namespace tiltmap::sync {
namespace {

constexpr double kDeg = M_PI / 180;
using tiltmap_lcm::ptu_command_t;
using tiltmap_lcm::sweep_status_t;

bool finite(std::initializer_list<double> v) {
  for (double x : v)
    if (!std::isfinite(x)) return false;
  return true;
}

int64_t steady_us() {
  using namespace std::chrono;
  return duration_cast<microseconds>(steady_clock::now().time_since_epoch()).count();
}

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
  o.wait_timeout_s = c.get_double("sync.wait_timeout_s", 0.5);
  o.max_queued_scans = static_cast<size_t>(std::max<int64_t>(1, c.get_int("sync.max_queued_scans", 16)));
  o.command_timeout_s = c.get_double("sync.command_timeout_s", 0.5);
  o.max_time_skew_s = c.get_double("sync.max_time_skew_s", 2.0);
  o.pan_init = c.get_double("pan_init_angle", 0.0) * kDeg;
  o.tilt_init = c.get_double("tilt_init_angle", -45.0) * kDeg;
  o.tilt_end = c.get_double("tilt_end_angle", 15.0) * kDeg;
  o.tilt_inc = c.get_double("tilt_inc_angle", 0.5) * kDeg;
  o.goto_speed = c.get_double("sync.goto_speed", 30.0) * kDeg;
  o.position_tolerance = c.get_double("sync.position_tolerance", 0.2) * kDeg;
  o.goto_timeout_s = c.get_double("sync.goto_timeout_s", 30.0);
  o.state_timeout_s = c.get_double("sync.state_timeout_s", 2.0);
  o.laser_timeout_s = c.get_double("sync.laser_timeout_s", 1.5);
  o.start_timeout_s = c.get_double("sync.start_timeout_s", 3.0);
  o.sweep_state_file = c.get_string("sync.sweep_state_file", "");
  for (const char* name : {"LASER_SCAN", "PTU_MOTION", "PTU_STATE", "PTU_COMMAND", "ROBOT_POSE",
                           "SWEEP_REQUEST", "SWEEP_STATUS", "POINTS", "ERRORS"}) {
    std::string key = name;
    std::transform(key.begin(), key.end(), key.begin(), ::tolower);
    o.channels[name] = c.get_string("channels." + key, name);
  }
  return o;
}

Synchronizer::Synchronizer(Service& svc, const SyncOptions& opt)
    : svc_(svc), opt_(opt), converter_(opt.mount, opt.converter), poses_(opt.initial_pose) {
  latencies_us_.assign(1000, 0.0);
  for (const char* c : {"scans_in", "scans_out", "points_out", "scans_wait_timeout", "scans_unplaced"})
    svc_.heartbeat().count(c, 0);
}

// Raw subscriptions decoded here, so that a message that does not decode is counted and logged
// (rejected_decode) instead of only printed by LCM.
template <class T>
struct Handler {
  Synchronizer* s;
  Service* svc;
  void (Synchronizer::*fn)(const T&);
  void handle(const lcm::ReceiveBuffer* rbuf, const std::string& channel) {
    T m;
    if (m.decode(rbuf->data, 0, static_cast<int>(rbuf->data_size)) < 0) {
      svc->reject("rejected_decode", "a message on " + channel + " does not decode as " +
                  T::getTypeName() + " (" + std::to_string(rbuf->data_size) + " bytes)");
      return;
    }
    (s->*fn)(m);
  }
};

template <class T>
static void subscribe_one(lcm::LCM& lc, const std::string& channel, Synchronizer* s, Service* svc,
                          void (Synchronizer::*fn)(const T&), int queue = 0) {
  auto* h = new Handler<T>{s, svc, fn};  // lives as long as the process
  lcm::Subscription* sub = lc.subscribe(channel, &Handler<T>::handle, h);
  if (queue > 0) sub->setQueueCapacity(queue);
}

void Synchronizer::subscribe() {
  auto& lc = svc_.lcm();
  subscribe_one(lc, opt_.ch("LASER_SCAN"), this, &svc_, &Synchronizer::on_scan, 64);
  subscribe_one(lc, opt_.ch("PTU_MOTION"), this, &svc_, &Synchronizer::on_motion, 64);
  subscribe_one(lc, opt_.ch("PTU_STATE"), this, &svc_, &Synchronizer::on_state, 64);
  subscribe_one(lc, opt_.ch("ROBOT_POSE"), this, &svc_, &Synchronizer::on_pose, 64);
  subscribe_one(lc, opt_.ch("PTU_COMMAND"), this, &svc_, &Synchronizer::on_command, 64);
  subscribe_one(lc, opt_.ch("ERRORS"), this, &svc_, &Synchronizer::on_error, 64);
  subscribe_one(lc, opt_.ch("SWEEP_REQUEST"), this, &svc_, &Synchronizer::on_sweep_request, 16);
}

// ---------------------------------------------------------------------------------- data path

void Synchronizer::on_scan(const tiltmap_lcm::laser_scan_t& m) {
  const int64_t t_in = steady_us();
  auto& hb = svc_.heartbeat();
  hb.count("scans_in");
  // The driver numbers its scans +1 each: a gap is a scan lost on the bus (noted before the
  // checks: a scan refused below did arrive).
  if (const int64_t lost = scan_seq_gaps_.note("", m.seq)) {
    hb.count("scans_seq_gaps", lost);
    log_once("scans_seq_gaps", std::to_string(lost) + " LASER_SCAN(s) before seq " + std::to_string(m.seq) +
                                   " never came (lost on the bus)");
  }
  std::ostringstream why;
  const int cluster = m.cluster;
  const int expected = cluster >= 1 ? (m.last_step - m.first_step + cluster) / cluster : -1;
  if (m.nranges <= 0 || m.nranges > 1024 || static_cast<size_t>(m.nranges) != m.ranges_mm.size() ||
      cluster < 1 || cluster > 99 || m.first_step < 0 || m.last_step > 1023 ||
      m.last_step < m.first_step || m.nranges != expected) {
    why << "scan " << m.seq << ": malformed length (nranges " << m.nranges << ", steps "
        << m.first_step << ".." << m.last_step << ", cluster " << cluster << ")";
    return svc_.reject("rejected_length", why.str());
  }
  if (!std::isfinite(m.scan_period_s) || m.scan_period_s < 0.05 || m.scan_period_s > 0.5) {
    why << "scan " << m.seq << ": scan_period_s " << m.scan_period_s << " outside 0.05..0.5";
    return svc_.reject("rejected_period", why.str());
  }
  const double skew = std::fabs(static_cast<double>(m.utime - m.scan_start_utime)) * 1e-6;
  if (skew > opt_.max_time_skew_s) {
    why << "scan " << m.seq << ": scan_start_utime " << m.scan_start_utime << " is " << skew
        << " s from its utime";
    return svc_.reject("rejected_time_jump", why.str());
  }
  if (m.scan_start_utime <= last_scan_start_) {
    why << "scan " << m.seq << ": starts at " << m.scan_start_utime << ", not after the previous "
        << last_scan_start_;
    return svc_.reject("rejected_time_backwards", why.str());
  }
  last_scan_start_ = m.scan_start_utime;
  bus_time_ = std::max(bus_time_, m.utime);
  scan_period_s_ = m.scan_period_s;
  last_scan_wall_ = wall_utime();
  if (queue_.size() >= opt_.max_queued_scans) {
    queue_.pop_front();
    hb.count("scans_queue_overflow");
    log_once("scans_queue_overflow", "scan queue full: dropped the oldest waiting scan");
  }
  queue_.push_back(QueuedScan{m, m.scan_start_utime + static_cast<int64_t>(m.scan_period_s * 1e6), t_in, false});
  process_queue();
}

bool Synchronizer::blocked(const QueuedScan& q) const {
  if (!pan_.known() || !tilt_.known()) return true;
  // A command seen before the scan ended may start a move inside it: wait for its PTU_MOTION.
  for (auto& [id, t] : pending_)
    if (t <= q.end_utime) return true;
  return false;
}

void Synchronizer::process_queue() {
  const bool expired = expire_pending();
  while (!queue_.empty()) {
    QueuedScan& q = queue_.front();
    if (!blocked(q)) {
      if (q.waited && expired) {
        // Released because the command it waited for was never answered.
        svc_.heartbeat().count("scans_wait_timeout");
        log_once("scans_wait_timeout", "scan " + std::to_string(q.msg.seq) +
                 ": no PTU_MOTION for a pending PTU_COMMAND in time; placed with the moves known");
      }
      place(q);
      queue_.pop_front();
      continue;
    }
    // Waiting too long (in bus time): place it with what is known, or drop it.
    if (bus_time_ - q.end_utime > static_cast<int64_t>(opt_.wait_timeout_s * 1e6)) {
      if (pan_.known() && tilt_.known()) {
        svc_.heartbeat().count("scans_wait_timeout");
        log_once("scans_wait_timeout", "scan " + std::to_string(q.msg.seq) +
                 ": no PTU_MOTION for a pending PTU_COMMAND in time; placed with the moves known");
        place(q);
      } else {
        svc_.heartbeat().count("scans_unplaced");
        log_once("scans_unplaced", "scan " + std::to_string(q.msg.seq) +
                 ": dropped, the PTU's position is unknown (no PTU_STATE or PTU_MOTION yet)");
      }
      queue_.pop_front();
      continue;
    }
    q.waited = true;
    break;
  }
}

bool Synchronizer::expire_pending() {
  bool any = false;
  for (auto it = pending_.begin(); it != pending_.end();) {
    // in double: a hostile utime near INT64_MAX must not overflow the difference
    if (static_cast<double>(bus_time_) - static_cast<double>(it->second) > opt_.command_timeout_s * 1e6) {
      svc_.heartbeat().count("commands_unanswered");
      log_once("commands_unanswered", "PTU_COMMAND " + std::to_string(it->first) +
               ": neither PTU_MOTION nor ERRORS in time");
      it = pending_.erase(it);
      any = true;
    } else {
      ++it;
    }
  }
  return any;
}

void Synchronizer::place(const QueuedScan& q) {
  const auto& m = q.msg;
  ScanData scan;
  scan.start_utime = m.scan_start_utime;
  scan.timing = ScanTiming{m.scan_period_s, m.first_step, m.cluster};
  scan.ranges_mm = m.ranges_mm.data();
  scan.n = m.nranges;
  auto& hb = svc_.heartbeat();
  // An axis seen moving with no move announced (sync started mid-move, or a PTU_MOTION lost):
  // where it pointed is unknown, so the scan is not placed rather than placed wrong.
  const bool pan_moving = last_state_.moving && last_state_.pan_steps != last_state_.pan_target_steps;
  const bool tilt_moving = last_state_.moving && last_state_.tilt_steps != last_state_.tilt_target_steps;
  if (have_state_ && ((pan_.empty() && pan_moving) || (tilt_.empty() && tilt_moving))) {
    hb.count("scans_unplaced_moving");
    log_once("scans_unplaced_moving", "scan " + std::to_string(m.seq) +
             ": the PTU is moving and no PTU_MOTION is known for it; not placed");
    return;
  }
  const ConvertStatus st = converter_.convert(scan, pan_, tilt_, poses_, &buf_);
  if (st == ConvertStatus::kMoving) {
    hb.count("scans_moving_skipped");  // algorithm 1 only
    return;
  }
  if (st != ConvertStatus::kOk) {
    hb.count("scans_unplaced");
    return;
  }
  for (int c = 0; c < 20; ++c)
    if (buf_.dropped_code[c]) hb.count("dropped_code_" + std::to_string(c), buf_.dropped_code[c]);
  if (buf_.dropped_invalid) hb.count("dropped_invalid", buf_.dropped_invalid);
  if (buf_.dropped_far) hb.count("dropped_far", buf_.dropped_far);

  tiltmap_lcm::point_cloud_t out;
  out.utime = m.utime;  // message time, not the wall clock: replays give the same bytes
  out.scan_seq = m.seq;
  out.sweep_id = sweep_id_for(m.scan_start_utime, q.end_utime);
  out.scan_start_utime = m.scan_start_utime;
  out.ground_truth = false;
  out.source = "sync";
  const size_t n = buf_.size();
  out.npoints = static_cast<int32_t>(n);
  out.xyz.resize(n);
  for (size_t i = 0; i < n; ++i) out.xyz[i] = {buf_.xyz[3 * i], buf_.xyz[3 * i + 1], buf_.xyz[3 * i + 2]};
  out.variance = buf_.variance;
  out.dt_s = buf_.dt;
  out.origin_index = buf_.origin_index;
  const size_t no = buf_.norigins();
  out.norigins = static_cast<int32_t>(no);
  out.origins.resize(no);
  for (size_t i = 0; i < no; ++i)
    out.origins[i] = {buf_.origins[3 * i], buf_.origins[3 * i + 1], buf_.origins[3 * i + 2]};
  svc_.lcm().publish(opt_.ch("POINTS"), &out);
  hb.count("scans_out");
  hb.count("points_out", static_cast<int64_t>(n));
  if (out.sweep_id >= 0) sweep_scan_placed(m.scan_start_utime, q.end_utime);
  record_latency(static_cast<double>(steady_us() - q.arrival_wall));
}

void Synchronizer::record_latency(double us) {
  latencies_us_[latency_k_++ % latencies_us_.size()] = us;
  auto& hb = svc_.heartbeat();
  if (latency_k_ % 50 == 0 || latency_k_ < 50) {
    const size_t n = std::min(latency_k_, latencies_us_.size());
    std::vector<double> v(latencies_us_.begin(), latencies_us_.begin() + n);
    const size_t k = std::min(n - 1, static_cast<size_t>(std::ceil(0.99 * n)) - 1);
    std::nth_element(v.begin(), v.begin() + k, v.end());
    const int64_t p99 = static_cast<int64_t>(v[k]);
    hb.count("latency_p99_us", p99 - hb.counter("latency_p99_us"));
    std::nth_element(v.begin(), v.begin() + n / 2, v.end());
    const int64_t p50 = static_cast<int64_t>(v[n / 2]);
    hb.count("latency_p50_us", p50 - hb.counter("latency_p50_us"));
  }
  const int64_t cur = static_cast<int64_t>(us);
  if (cur > hb.counter("latency_max_us")) hb.count("latency_max_us", cur - hb.counter("latency_max_us"));
}

void Synchronizer::on_motion(const tiltmap_lcm::ptu_motion_t& m) {
  std::ostringstream why;
  why << "PTU_MOTION " << m.seq << " (request " << m.request_id << "): ";
  if (m.axis != ptu_command_t::AXIS_PAN && m.axis != ptu_command_t::AXIS_TILT) {
    why << "axis " << int(m.axis) << " is neither pan nor tilt";
    return svc_.reject("rejected_axis", why.str());
  }
  if (!finite({m.from_rad, m.to_rad, m.speed_rad_s, m.base_speed_rad_s, m.accel_rad_s2,
               m.start_speed_rad_s})) {
    why << "a non-finite number";
    return svc_.reject("rejected_nan", why.str());
  }
  if (!(m.speed_rad_s > 0) || m.base_speed_rad_s < 0) {
    why << "speed " << m.speed_rad_s << " rad/s, base " << m.base_speed_rad_s << ": must be > 0, >= 0";
    return svc_.reject("rejected_speed", why.str());
  }
  if (m.speed_rad_s > m.base_speed_rad_s && !(m.accel_rad_s2 > 0)) {
    why << "acceleration " << m.accel_rad_s2 << " rad/s^2 must be > 0";
    return svc_.reject("rejected_accel", why.str());
  }
  if (std::fabs(static_cast<double>(m.t0_utime - m.utime)) * 1e-6 > opt_.max_time_skew_s) {
    why << "t0 " << m.t0_utime << " is far from its utime " << m.utime;
    return svc_.reject("rejected_time_jump", why.str());
  }
  if (m.t0_utime < last_t0_[m.axis]) {
    why << "t0 " << m.t0_utime << " before the previous move's " << last_t0_[m.axis];
    return svc_.reject("rejected_time_backwards", why.str());
  }
  last_t0_[m.axis] = m.t0_utime;
  bus_time_ = std::max(bus_time_, m.utime);
  MoveParams p{m.from_rad, m.to_rad, m.speed_rad_s, m.base_speed_rad_s, m.accel_rad_s2, m.start_speed_rad_s};
  AxisMove move{m.t0_utime, m.request_id, TiltProfile(p)};
  (m.axis == ptu_command_t::AXIS_PAN ? pan_ : tilt_).add_move(move);
  svc_.heartbeat().count("motions_in");
  if (m.request_id != 0) pending_.erase(m.request_id);
  if (m.request_id != 0 && m.request_id == sweep_request_cmd_ && m.axis == ptu_command_t::AXIS_TILT &&
      sweep_state_ == SweepState::kSweeping && !sweep_motion_known_) {
    sweep_motion_known_ = true;
    sweep_t0_ = m.t0_utime;
    sweep_end_ = move.end_utime();
    windows_.push_back(SweepWindow{sweep_id_, sweep_t0_, sweep_end_});
    while (windows_.size() > 64) windows_.pop_front();
  }
  process_queue();
}

void Synchronizer::on_state(const tiltmap_lcm::ptu_state_t& m) {
  if (!finite({m.pan_rad, m.tilt_rad})) {
    return svc_.reject("rejected_nan", "PTU_STATE: non-finite pan/tilt");
  }
  bus_time_ = std::max(bus_time_, m.utime);
  if (!m.connected) {
    svc_.heartbeat().count("ptu_disconnected_states");
  } else {
    // The position at rest before any announced move.
    if (pan_.empty()) pan_.set_rest_position(m.pan_rad);
    if (tilt_.empty()) tilt_.set_rest_position(m.tilt_rad);
  }
  last_state_ = m;
  have_state_ = true;
  last_state_wall_ = wall_utime();
  process_queue();
  if (sweep_state_ == SweepState::kMovingToStart) on_tick(last_state_wall_);
}

void Synchronizer::on_pose(const tiltmap_lcm::pose2d_t& m) {
  if (!finite({m.x, m.y, m.theta, m.vx, m.vy, m.omega})) {
    return svc_.reject("rejected_nan", "ROBOT_POSE at " + std::to_string(m.utime) + ": non-finite value");
  }
  if (m.utime < last_pose_utime_) {
    return svc_.reject("rejected_time_backwards", "ROBOT_POSE at " + std::to_string(m.utime) +
                       ": before the previous one " + std::to_string(last_pose_utime_));
  }
  last_pose_utime_ = m.utime;
  poses_.add(Pose2D{m.utime, m.x, m.y, m.theta, m.vx, m.vy, m.omega});
}

void Synchronizer::on_command(const tiltmap_lcm::ptu_command_t& m) {
  // Anyone's move (ours too) will be announced on PTU_MOTION: scans after it wait for that.
  const bool moves = m.kind == ptu_command_t::MOVE_ABSOLUTE || m.kind == ptu_command_t::MOVE_RELATIVE ||
                     m.kind == ptu_command_t::HALT;
  const bool respeed = m.kind == ptu_command_t::SET_SPEED &&
                       (pan_.moving_during(m.utime, m.utime) || tilt_.moving_during(m.utime, m.utime));
  if ((moves || respeed) && m.request_id != 0) {
    pending_[m.request_id] = m.utime;
    bus_time_ = std::max(bus_time_, m.utime);
  }
}

void Synchronizer::on_error(const tiltmap_lcm::error_t& m) {
  if (m.request_id == 0) return;
  pending_.erase(m.request_id);
  if (sweep_state_ != SweepState::kIdle && (m.request_id == goto_request_ || m.request_id == sweep_request_cmd_))
    fail_sweep("PTU refused the command (" + m.source + ": " + m.reason + ")");
  process_queue();
}

// -------------------------------------------------------------------------------------- sweeps

int64_t Synchronizer::sweep_id_for(int64_t start, int64_t end) const {
  for (auto it = windows_.rbegin(); it != windows_.rend(); ++it)
    if (end >= it->t0 && start <= it->end) return it->sweep_id;
  return -1;
}

int64_t Synchronizer::send_move(int8_t axes, double pan, double tilt, double speed) {
  ptu_command_t c;
  c.utime = wall_utime();
  c.request_id = (static_cast<int64_t>(getpid()) << 24) + (++command_counter_);
  c.sender = svc_.name();
  c.kind = ptu_command_t::MOVE_ABSOLUTE;
  c.axes = axes;
  c.pan = pan;
  c.tilt = tilt;
  c.pan_speed_rad_s = (axes & ptu_command_t::AXIS_PAN) ? speed : 0;
  c.tilt_speed_rad_s = (axes & ptu_command_t::AXIS_TILT) ? speed : 0;
  svc_.lcm().publish(opt_.ch("PTU_COMMAND"), &c);
  return c.request_id;
}

void Synchronizer::publish_status(int8_t state, const std::string& message) {
  sweep_status_t s;
  s.utime = wall_utime();
  s.request_id = request_.request_id;
  s.sweep_id = sweep_id_;
  s.state = state;
  s.pan_index = pan_index_;
  s.npans = static_cast<int32_t>(pans_.size());
  s.progress = progress_;
  s.scans = request_scans_;
  s.message = message;
  svc_.lcm().publish(opt_.ch("SWEEP_STATUS"), &s);
  remember_sweep(state == sweep_status_t::DONE || state == sweep_status_t::FAILED);
}

// The state file holds one line, "request_id sweep_id sender", while a request is under way; it is
// written once per request and pan (not per scan: no I/O in the scan path) and removed at its end.
void Synchronizer::remember_sweep(bool ended) {
  if (opt_.sweep_state_file.empty()) return;
  if (ended) {
    std::remove(opt_.sweep_state_file.c_str());
    remembered_request_ = -1;
    remembered_sweep_ = -1;
    return;
  }
  if (remembered_request_ == request_.request_id && remembered_sweep_ == sweep_id_) return;
  std::string sender = request_.sender.substr(0, 64);
  for (char& ch : sender)
    if (!std::isgraph(static_cast<unsigned char>(ch))) ch = '_';
  const std::string line = std::to_string(request_.request_id) + " " + std::to_string(sweep_id_) + " " +
                           (sender.empty() ? "-" : sender) + "\n";
  try {
    write_file_atomically(opt_.sweep_state_file, std::vector<uint8_t>(line.begin(), line.end()));
    remembered_request_ = request_.request_id;
    remembered_sweep_ = sweep_id_;
  } catch (const std::exception& e) {
    log_once("sweep_state_file", std::string("cannot write the sweep state file: ") + e.what());
    svc_.heartbeat().count("sweep_state_write_errors");
  }
}

void Synchronizer::report_lost_sweep() {
  if (opt_.sweep_state_file.empty()) return;
  std::ifstream in(opt_.sweep_state_file);
  if (!in) return;
  long long request_id = 0, sweep_id = -1;
  std::string sender;
  const bool ok = static_cast<bool>(in >> request_id >> sweep_id >> sender);
  in.close();
  std::remove(opt_.sweep_state_file.c_str());
  if (!ok) {
    log_warn("sweep state file " + opt_.sweep_state_file + " unreadable: removed");
    return;
  }
  const std::string why = "sync restarted mid-sweep: request " + std::to_string(request_id) + " from '" + sender +
                          "' (sweep " + std::to_string(sweep_id) + ") was lost; request it again";
  log_warn(why);
  svc_.heartbeat().count("sweeps_lost_to_restart");
  sweep_status_t s;
  s.utime = wall_utime();
  s.request_id = request_id;
  s.sweep_id = sweep_id;
  s.state = sweep_status_t::FAILED;
  s.pan_index = 0;
  s.npans = 0;
  s.progress = 0;
  s.scans = 0;
  s.message = why;
  svc_.lcm().publish(opt_.ch("SWEEP_STATUS"), &s);
}

void Synchronizer::on_sweep_request(const tiltmap_lcm::sweep_request_t& m) {
  auto refuse = [&](const std::string& why) {
    svc_.reject("rejected_sweep", "SWEEP_REQUEST " + std::to_string(m.request_id) + ": " + why);
    sweep_status_t s;
    s.utime = wall_utime();
    s.request_id = m.request_id;
    s.sweep_id = -1;
    s.state = sweep_status_t::FAILED;
    s.pan_index = 0;
    s.npans = m.npans;
    s.progress = 0;
    s.scans = 0;
    s.message = why;
    svc_.lcm().publish(opt_.ch("SWEEP_STATUS"), &s);
  };
  if (sweep_state_ != SweepState::kIdle && m.request_id == request_.request_id) {
    svc_.heartbeat().count("sweep_requests_repeated");  // a client sending it again (UDP)
    return;
  }
  if (sweep_state_ != SweepState::kIdle)
    return refuse("busy with request " + std::to_string(request_.request_id));
  std::vector<double> pans(m.pans_rad.begin(), m.pans_rad.end());
  if (pans.empty()) pans.push_back(opt_.pan_init);
  for (double p : pans)
    if (!std::isfinite(p)) return refuse("a pan is not a finite number");
  if (!finite({m.tilt_init_rad, m.tilt_end_rad, m.tilt_inc_rad}))
    return refuse("tilt_init/tilt_end/tilt_inc must be finite");
  if (!(m.tilt_inc_rad > 0) || m.tilt_inc_rad > 10 * kDeg)
    return refuse("tilt_inc must be in (0, 10] degrees");
  if (std::fabs(m.tilt_end_rad - m.tilt_init_rad) < 1e-6) return refuse("tilt_init equals tilt_end");
  request_ = m;
  pans_ = pans;
  pan_index_ = 0;
  request_scans_ = 0;
  progress_ = 0;
  svc_.heartbeat().count("sweep_requests");
  log_info("sweep request " + std::to_string(m.request_id) + " from '" + m.sender + "': " +
           std::to_string(pans.size()) + " pan(s)");
  start_pan(wall_utime());
}

void Synchronizer::start_pan(int64_t wall_now) {
  sweep_state_ = SweepState::kMovingToStart;
  sweep_id_ = -1;
  sweep_motion_known_ = false;
  goto_request_ = send_move(ptu_command_t::AXIS_PAN | ptu_command_t::AXIS_TILT, pans_[pan_index_],
                            request_.tilt_init_rad, opt_.goto_speed);
  goto_wall_ = phase_wall_ = wall_now;
  publish_status(sweep_status_t::MOVING_TO_START);
}

void Synchronizer::fail_sweep(const std::string& why) {
  log_warn("sweep request " + std::to_string(request_.request_id) + " failed: " + why);
  svc_.heartbeat().count("sweeps_failed");
  sweep_state_ = SweepState::kIdle;
  publish_status(sweep_status_t::FAILED, why);
  sweep_id_ = -1;
}

void Synchronizer::sweep_scan_placed(int64_t start, int64_t end) {
  if (sweep_state_ != SweepState::kSweeping || !sweep_motion_known_) return;
  ++request_scans_;
  const double span = std::max<double>(1.0, static_cast<double>(sweep_end_ - sweep_t0_));
  const double frac = std::clamp((end - sweep_t0_) / span, 0.0, 1.0);
  progress_ = static_cast<float>((pan_index_ + frac) / pans_.size());
  if (end >= sweep_end_) {
    finish_pan(wall_utime());
  } else {
    publish_status(sweep_status_t::SWEEPING);
  }
}

void Synchronizer::finish_pan(int64_t wall_now) {
  svc_.heartbeat().count("sweeps_done");
  ++pan_index_;
  if (pan_index_ >= static_cast<int>(pans_.size())) {
    pan_index_ = static_cast<int>(pans_.size()) - 1;
    progress_ = 1;
    sweep_state_ = SweepState::kIdle;
    publish_status(sweep_status_t::DONE);
    log_info("sweep request " + std::to_string(request_.request_id) + " done");
    return;
  }
  publish_status(sweep_status_t::SWEEPING);
  start_pan(wall_now);
}

void Synchronizer::on_tick(int64_t now) {
  // Time this process did not run (descheduled on a loaded computer, stopped, a handler that took
  // long) is not silence of the devices: what they sent meanwhile is still on its way in (LCM's
  // receive thread hands it over only now).  The clocks the timeouts are judged by move on by it.
  // (Seen in CI: a sweep FAILED "laser silent" with the laser running.)
  if (last_tick_wall_ > 0 && now - last_tick_wall_ > kStallUs) {
    const int64_t gap = now - last_tick_wall_;
    for (int64_t* t : {&last_scan_wall_, &last_state_wall_, &phase_wall_})  // (not those set since)
      if (*t > 0 && *t <= last_tick_wall_) *t = std::min(*t + gap, now);
    svc_.heartbeat().count("stalls");
    log_once("stall", "this process did not run for " + std::to_string(gap / 1000) +
                          " ms; the device timeouts do not count that time");
  }
  last_tick_wall_ = std::max(last_tick_wall_, now);
  // Scans can also be released by the passing of bus time alone.
  if (!queue_.empty()) process_queue();
  if (sweep_state_ == SweepState::kIdle) return;
  auto since = [&](int64_t t) { return (now - t) * 1e-6; };
  if (!have_state_ || since(last_state_wall_) > opt_.state_timeout_s) {
    if (since(phase_wall_) > opt_.state_timeout_s)
      return fail_sweep("no PTU_STATE for " + std::to_string(opt_.state_timeout_s) + " s (PTU driver down?)");
    return;
  }
  if (sweep_state_ == SweepState::kMovingToStart) {
    const auto& s = last_state_;
    const bool there = std::fabs(s.pan_rad - pans_[pan_index_]) <= opt_.position_tolerance &&
                       std::fabs(s.tilt_rad - request_.tilt_init_rad) <= opt_.position_tolerance &&
                       !s.moving && s.utime > goto_wall_;
    if (!there) {
      if (since(goto_wall_) > opt_.goto_timeout_s)
        fail_sweep("the PTU did not reach the start (pan " + std::to_string(pans_[pan_index_] / kDeg) +
                   ", tilt " + std::to_string(request_.tilt_init_rad / kDeg) + " deg) in " +
                   std::to_string(opt_.goto_timeout_s) + " s");
      return;
    }
    if (last_scan_wall_ == 0 || since(last_scan_wall_) > opt_.laser_timeout_s || !(scan_period_s_ > 0))
      return fail_sweep("laser silent: no LASER_SCAN for " + std::to_string(opt_.laser_timeout_s) + " s");
    // docs/design.md §4: one revolution per tilt_inc, v = tilt_inc · f (f measured from the scan stream).
    const double v = request_.tilt_inc_rad / scan_period_s_;
    sweep_id_ = ++sweep_counter_;
    sweep_request_cmd_ = send_move(ptu_command_t::AXIS_TILT, 0, request_.tilt_end_rad, v);
    sweep_state_ = SweepState::kSweeping;
    phase_wall_ = now;
    log_info("sweep " + std::to_string(sweep_id_) + ": tilt " + std::to_string(request_.tilt_init_rad / kDeg) +
             " -> " + std::to_string(request_.tilt_end_rad / kDeg) + " deg at " + std::to_string(v / kDeg) +
             " deg/s (f = " + std::to_string(1.0 / scan_period_s_) + " Hz)");
    publish_status(sweep_status_t::SWEEPING);
    return;
  }
  // Sweeping.
  if (!sweep_motion_known_) {
    if (since(phase_wall_) > opt_.start_timeout_s)
      fail_sweep("the PTU did not start the tilt move (no PTU_MOTION for request " +
                 std::to_string(sweep_request_cmd_) + ")");
    return;
  }
  if (since(last_scan_wall_) > opt_.laser_timeout_s)
    return fail_sweep("laser silent: no LASER_SCAN for " + std::to_string(opt_.laser_timeout_s) + " s");
  const double expected_s = (sweep_end_ - sweep_t0_) * 1e-6;
  if (since(phase_wall_) > 2 * expected_s + 10)
    fail_sweep("the sweep took more than twice its " + std::to_string(expected_s) + " s");
}

}  // namespace tiltmap::sync
