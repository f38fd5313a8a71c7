#include "sync_process.h"

#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <string>
#include <tiltmap_lcm/point_cloud_t.hpp>
#include <tiltmap_lcm/sweep_status_t.hpp>

namespace tiltmap::sync {
namespace {

using tiltmap_lcm::ptu_command_t;
using tiltmap_lcm::sweep_status_t;

static_assert(kAxisPan == ptu_command_t::AXIS_PAN && kAxisTilt == ptu_command_t::AXIS_TILT);
static_assert(static_cast<int8_t>(SweepPhase::kMovingToStart) == sweep_status_t::MOVING_TO_START &&
              static_cast<int8_t>(SweepPhase::kSweeping) == sweep_status_t::SWEEPING &&
              static_cast<int8_t>(SweepPhase::kDone) == sweep_status_t::DONE &&
              static_cast<int8_t>(SweepPhase::kFailed) == sweep_status_t::FAILED);

int64_t steady_us() {
  using namespace std::chrono;
  return duration_cast<microseconds>(steady_clock::now().time_since_epoch()).count();
}

// Our PTU_COMMAND request ids: the pid in the high bits, so that a restarted sync's do not repeat.
SweepOptions with_command_ids(SweepOptions o) {
  o.command_id_base = static_cast<int64_t>(getpid()) << 24;
  return o;
}

}  // namespace

SyncProcess::SyncProcess(Service& svc, const SyncOptions& opt)
    : svc_(svc),
      opt_(opt),
      queue_(
          opt.mount, opt.converter, opt.initial_pose, opt.queue,
          [this](const std::string& c, int64_t n) { svc_.heartbeat().count(c, n); },
          [this](const PlacedScan& p) { publish_points(p); }),
      sweep_(with_command_ids(opt.sweep),
             SweepController::Callbacks{[this](const PtuMove& m) { send_move(m); },
                                        [this](const SweepStatus& s) { publish_status(s); },
                                        [this](const std::string& c, int64_t n) { svc_.heartbeat().count(c, n); },
                                        [] { return wall_utime(); }}) {
  latencies_us_.assign(1000, 0.0);
  for (const char* c : {"scans_in", "scans_out", "points_out", "scans_wait_timeout", "scans_unplaced"})
    svc_.heartbeat().count(c, 0);
}

// Each message decoded and checked by Service::subscribe_checked (rejected_decode), at most 64
// waiting per channel (16 sweep requests).
void SyncProcess::subscribe() {
  svc_.subscribe_checked(opt_.ch("LASER_SCAN"), &SyncProcess::on_scan, this, 64);
  svc_.subscribe_checked(opt_.ch("PTU_MOTION"), &SyncProcess::on_motion, this, 64);
  svc_.subscribe_checked(opt_.ch("PTU_STATE"), &SyncProcess::on_state, this, 64);
  svc_.subscribe_checked(opt_.ch("ROBOT_POSE"), &SyncProcess::on_pose, this, 64);
  svc_.subscribe_checked(opt_.ch("PTU_COMMAND"), &SyncProcess::on_command, this, 64);
  svc_.subscribe_checked(opt_.ch("ERRORS"), &SyncProcess::on_error, this, 64);
  svc_.subscribe_checked(opt_.ch("SWEEP_REQUEST"), &SyncProcess::on_sweep_request, this, 16);
}

// ------------------------------------------------------------------------------------- inputs
// Each goes to the scan queue first (which checks it), then to the sweep controller, then the
// queue releases what it can: a sweep's window must be known before its scans leave, and a sweep
// failed by a refusal before its scans count for it.

void SyncProcess::on_scan(const tiltmap_lcm::laser_scan_t& m) {
  const int64_t t_in = steady_us();
  auto& hb = svc_.heartbeat();
  hb.count("scans_in");
  // The driver numbers its scans +1 each: a gap is a scan lost on the bus (noted before the
  // checks: a scan refused by the queue did arrive).
  if (const int64_t lost = scan_seq_gaps_.note("", m.seq)) {
    hb.count("scans_seq_gaps", lost);
    log_once("scans_seq_gaps", std::to_string(lost) + " LASER_SCAN(s) before seq " + std::to_string(m.seq) +
                                   " never came (lost on the bus)");
  }
  LaserScan s;
  s.utime = m.utime;
  s.seq = m.seq;
  s.start_utime = m.scan_start_utime;
  s.period_s = m.scan_period_s;
  s.first_step = m.first_step;
  s.last_step = m.last_step;
  s.cluster = m.cluster;
  s.nranges = m.nranges;
  s.ranges_mm = m.ranges_mm;
  if (!queue_.add_scan(std::move(s), t_in)) return;
  sweep_.on_scan(m.scan_period_s);
  queue_.release();
}

void SyncProcess::on_motion(const tiltmap_lcm::ptu_motion_t& m) {
  PtuMotion mo;
  mo.utime = m.utime;
  mo.seq = m.seq;
  mo.request_id = m.request_id;
  mo.axis = m.axis;
  mo.t0_utime = m.t0_utime;
  mo.from_rad = m.from_rad;
  mo.to_rad = m.to_rad;
  mo.speed_rad_s = m.speed_rad_s;
  mo.base_speed_rad_s = m.base_speed_rad_s;
  mo.accel_rad_s2 = m.accel_rad_s2;
  mo.start_speed_rad_s = m.start_speed_rad_s;
  const AxisMove* move = queue_.add_motion(mo);
  if (!move) return;
  sweep_.on_motion(mo.axis, *move);
  queue_.release();
}

void SyncProcess::on_state(const tiltmap_lcm::ptu_state_t& m) {
  PtuState s;
  s.utime = m.utime;
  s.connected = m.connected;
  s.moving = m.moving;
  s.pan_steps = m.pan_steps;
  s.tilt_steps = m.tilt_steps;
  s.pan_target_steps = m.pan_target_steps;
  s.tilt_target_steps = m.tilt_target_steps;
  s.pan_rad = m.pan_rad;
  s.tilt_rad = m.tilt_rad;
  if (!queue_.add_state(s)) return;
  sweep_.on_state(s);
  queue_.release();
  // On the way to a sweep's start: a state that shows the PTU there starts the sweep now.
  if (sweep_.phase() == SweepPhase::kMovingToStart) on_tick(sweep_.last_state_wall());
}

void SyncProcess::on_pose(const tiltmap_lcm::pose2d_t& m) {
  queue_.add_pose(Pose2D{m.utime, m.x, m.y, m.theta, m.vx, m.vy, m.omega});
}

void SyncProcess::on_command(const tiltmap_lcm::ptu_command_t& m) {
  PtuCommand c;
  c.utime = m.utime;
  c.request_id = m.request_id;
  if (m.kind == ptu_command_t::MOVE_ABSOLUTE || m.kind == ptu_command_t::MOVE_RELATIVE || m.kind == ptu_command_t::HALT)
    c.kind = PtuCommand::Kind::kMove;
  else if (m.kind == ptu_command_t::SET_SPEED)
    c.kind = PtuCommand::Kind::kSetSpeed;
  queue_.add_command(c);
}

void SyncProcess::on_error(const tiltmap_lcm::error_t& m) {
  if (m.request_id == 0) return;
  queue_.command_refused(m.request_id);
  sweep_.on_error(m.request_id, m.source, m.reason);
  queue_.release();
}

void SyncProcess::on_sweep_request(const tiltmap_lcm::sweep_request_t& m) {
  SweepRequest r;
  r.request_id = m.request_id;
  r.sender = m.sender;
  r.pans_rad = m.pans_rad;
  r.tilt_init_rad = m.tilt_init_rad;
  r.tilt_end_rad = m.tilt_end_rad;
  r.tilt_inc_rad = m.tilt_inc_rad;
  sweep_.on_request(r);
}

void SyncProcess::on_tick(int64_t now) {
  sweep_.note_tick(now);
  // Scans can also be released by the passing of bus time alone.
  if (!queue_.empty()) queue_.release();
  sweep_.check_timeouts(now);
}

// ------------------------------------------------------------------------------------ outputs

void SyncProcess::publish_points(const PlacedScan& p) {
  const LaserScan& m = p.scan;
  const PointBuffer& buf = p.points;
  tiltmap_lcm::point_cloud_t out;
  out.utime = m.utime;  // message time, not the wall clock: replays give the same bytes
  out.scan_seq = m.seq;
  out.sweep_id = sweep_.sweep_id_for(m.start_utime, p.end_utime);
  out.scan_start_utime = m.start_utime;
  out.ground_truth = false;
  out.source = "sync";
  const size_t n = buf.size();
  out.npoints = static_cast<int32_t>(n);
  out.xyz.resize(n);
  for (size_t i = 0; i < n; ++i) out.xyz[i] = {buf.xyz[3 * i], buf.xyz[3 * i + 1], buf.xyz[3 * i + 2]};
  out.variance = buf.variance;
  out.dt_s = buf.dt;
  out.origin_index = buf.origin_index;
  const size_t no = buf.norigins();
  out.norigins = static_cast<int32_t>(no);
  out.origins.resize(no);
  for (size_t i = 0; i < no; ++i) out.origins[i] = {buf.origins[3 * i], buf.origins[3 * i + 1], buf.origins[3 * i + 2]};
  svc_.lcm().publish(opt_.ch("POINTS"), &out);
  auto& hb = svc_.heartbeat();
  hb.count("scans_out");
  hb.count("points_out", static_cast<int64_t>(n));
  sweep_.scan_placed(out.sweep_id, p.end_utime);
  record_latency(static_cast<double>(steady_us() - p.arrival));
}

void SyncProcess::send_move(const PtuMove& move) {
  ptu_command_t c;
  c.utime = move.utime;
  c.request_id = move.request_id;
  c.sender = svc_.name();
  c.kind = ptu_command_t::MOVE_ABSOLUTE;
  c.axes = static_cast<int8_t>(move.axes);
  c.pan = move.pan;
  c.tilt = move.tilt;
  c.pan_speed_rad_s = move.pan_speed_rad_s;
  c.tilt_speed_rad_s = move.tilt_speed_rad_s;
  svc_.lcm().publish(opt_.ch("PTU_COMMAND"), &c);
}

void SyncProcess::publish_status(const SweepStatus& status) {
  sweep_status_t s;
  s.utime = status.utime;
  s.request_id = status.request_id;
  s.sweep_id = status.sweep_id;
  s.state = static_cast<int8_t>(status.state);
  s.pan_index = status.pan_index;
  s.npans = status.npans;
  s.progress = status.progress;
  s.scans = status.scans;
  s.message = status.message;
  svc_.lcm().publish(opt_.ch("SWEEP_STATUS"), &s);
}

// From a scan's arrival to its POINTS published, over the last 1000 scans.
void SyncProcess::record_latency(double us) {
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

}  // namespace tiltmap::sync
