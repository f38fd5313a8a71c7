#include "sweep_controller.h"

#include <algorithm>
#include <cctype>
#include <cstdio>
#include <exception>
#include <fstream>
#include <utility>

#include "tiltmap/atomic_file.h"
#include "tiltmap/log.h"

namespace tiltmap::sync {
namespace {

constexpr double kDeg = M_PI / 180;

}  // namespace

SweepController::SweepController(const SweepOptions& options, Callbacks callbacks)
    : opt_(options), cb_(std::move(callbacks)) {}

int64_t SweepController::sweep_id_for(int64_t start, int64_t end) const {
  for (auto it = windows_.rbegin(); it != windows_.rend(); ++it)
    if (end >= it->t0 && start <= it->end) return it->sweep_id;
  return -1;
}

int64_t SweepController::send_move(int axes, double pan, double tilt, double speed) {
  PtuMove c;
  c.utime = cb_.wall_clock();
  c.request_id = opt_.command_id_base + (++command_counter_);
  c.axes = axes;
  c.pan = pan;
  c.tilt = tilt;
  c.pan_speed_rad_s = (axes & kAxisPan) ? speed : 0;
  c.tilt_speed_rad_s = (axes & kAxisTilt) ? speed : 0;
  cb_.send_move(c);
  return c.request_id;
}

void SweepController::publish_status(SweepPhase state, const std::string& message) {
  SweepStatus s;
  s.utime = cb_.wall_clock();
  s.request_id = request_.request_id;
  s.sweep_id = sweep_id_;
  s.state = state;
  s.pan_index = pan_index_;
  s.npans = static_cast<int32_t>(pans_.size());
  s.progress = progress_;
  s.scans = request_scans_;
  s.message = message;
  cb_.publish_status(s);
  remember_sweep(state == SweepPhase::kDone || state == SweepPhase::kFailed);
}

// The state file holds one line, "request_id sweep_id sender", while a request is under way; it is
// written once per request and pan (not per scan: no I/O in the scan path) and removed at its end.
void SweepController::remember_sweep(bool ended) {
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
    cb_.count("sweep_state_write_errors", 1);
  }
}

void SweepController::report_lost_sweep() {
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
  cb_.count("sweeps_lost_to_restart", 1);
  SweepStatus s;
  s.utime = cb_.wall_clock();
  s.request_id = request_id;
  s.sweep_id = sweep_id;
  s.state = SweepPhase::kFailed;
  s.message = why;
  cb_.publish_status(s);
}

void SweepController::on_request(const SweepRequest& m) {
  auto refuse = [&](const std::string& why) {
    cb_.count("rejected_sweep", 1);
    log_once("rejected_sweep", "SWEEP_REQUEST " + std::to_string(m.request_id) + ": " + why);
    SweepStatus s;
    s.utime = cb_.wall_clock();
    s.request_id = m.request_id;
    s.sweep_id = -1;
    s.state = SweepPhase::kFailed;
    s.npans = static_cast<int32_t>(m.pans_rad.size());
    s.message = why;
    cb_.publish_status(s);
  };
  if (state_ != SweepPhase::kIdle && m.request_id == request_.request_id) {
    cb_.count("sweep_requests_repeated", 1);  // a client sending it again (UDP)
    return;
  }
  if (state_ != SweepPhase::kIdle) return refuse("busy with request " + std::to_string(request_.request_id));
  std::vector<double> pans(m.pans_rad.begin(), m.pans_rad.end());
  if (pans.empty()) pans.push_back(opt_.pan_init);
  for (double p : pans)
    if (!std::isfinite(p)) return refuse("a pan is not a finite number");
  if (!std::isfinite(m.tilt_init_rad) || !std::isfinite(m.tilt_end_rad) || !std::isfinite(m.tilt_inc_rad))
    return refuse("tilt_init/tilt_end/tilt_inc must be finite");
  if (!(m.tilt_inc_rad > 0) || m.tilt_inc_rad > 10 * kDeg) return refuse("tilt_inc must be in (0, 10] degrees");
  if (std::fabs(m.tilt_end_rad - m.tilt_init_rad) < 1e-6) return refuse("tilt_init equals tilt_end");
  request_ = m;
  pans_ = pans;
  pan_index_ = 0;
  request_scans_ = 0;
  progress_ = 0;
  cb_.count("sweep_requests", 1);
  log_info("sweep request " + std::to_string(m.request_id) + " from '" + m.sender +
           "': " + std::to_string(pans.size()) + " pan(s)");
  start_pan(cb_.wall_clock());
}

void SweepController::on_scan(double period_s) {
  scan_period_s_ = period_s;
  last_scan_wall_ = cb_.wall_clock();
}

void SweepController::on_state(const PtuState& s) {
  last_state_ = s;
  have_state_ = true;
  last_state_wall_ = cb_.wall_clock();
}

void SweepController::on_motion(int axis, const AxisMove& move) {
  // The tilt move of the sweep under way: its time span is the sweep's.
  if (move.request_id != 0 && move.request_id == sweep_request_cmd_ && axis == kAxisTilt &&
      state_ == SweepPhase::kSweeping && !sweep_motion_known_) {
    sweep_motion_known_ = true;
    sweep_t0_ = move.t0_utime;
    sweep_end_ = move.end_utime();
    windows_.push_back(SweepWindow{sweep_id_, sweep_t0_, sweep_end_});
    while (windows_.size() > 64) windows_.pop_front();
  }
}

void SweepController::on_error(int64_t request_id, const std::string& source, const std::string& reason) {
  if (state_ != SweepPhase::kIdle && request_id != 0 &&
      (request_id == goto_request_ || request_id == sweep_request_cmd_))
    fail_sweep("PTU refused the command (" + source + ": " + reason + ")");
}

void SweepController::start_pan(int64_t wall_now) {
  state_ = SweepPhase::kMovingToStart;
  sweep_id_ = -1;
  sweep_motion_known_ = false;
  goto_request_ = send_move(kAxisPan | kAxisTilt, pans_[pan_index_], request_.tilt_init_rad, opt_.goto_speed);
  goto_wall_ = phase_wall_ = wall_now;
  publish_status(SweepPhase::kMovingToStart);
}

void SweepController::fail_sweep(const std::string& why) {
  log_warn("sweep request " + std::to_string(request_.request_id) + " failed: " + why);
  cb_.count("sweeps_failed", 1);
  state_ = SweepPhase::kIdle;
  publish_status(SweepPhase::kFailed, why);
  sweep_id_ = -1;
}

void SweepController::scan_placed(int64_t sweep_id, int64_t end) {
  if (sweep_id < 0) return;
  if (state_ != SweepPhase::kSweeping || !sweep_motion_known_) return;
  ++request_scans_;
  const double span = std::max<double>(1.0, static_cast<double>(sweep_end_ - sweep_t0_));
  const double frac = std::clamp((end - sweep_t0_) / span, 0.0, 1.0);
  progress_ = static_cast<float>((pan_index_ + frac) / pans_.size());
  if (end >= sweep_end_) {
    finish_pan(cb_.wall_clock());
  } else {
    publish_status(SweepPhase::kSweeping);
  }
}

void SweepController::finish_pan(int64_t wall_now) {
  cb_.count("sweeps_done", 1);
  ++pan_index_;
  if (pan_index_ >= static_cast<int>(pans_.size())) {
    pan_index_ = static_cast<int>(pans_.size()) - 1;
    progress_ = 1;
    state_ = SweepPhase::kIdle;
    publish_status(SweepPhase::kDone);
    log_info("sweep request " + std::to_string(request_.request_id) + " done");
    return;
  }
  publish_status(SweepPhase::kSweeping);
  start_pan(wall_now);
}

void SweepController::note_tick(int64_t now) {
  // Time this process did not run (descheduled on a loaded computer, stopped, a handler that took
  // long) is not silence of the devices: what they sent meanwhile is still on its way in (LCM's
  // receive thread hands it over only now).  The clocks the timeouts are judged by move on by it.
  // (Seen in CI: a sweep FAILED "laser silent" with the laser running.)
  if (last_tick_wall_ > 0 && now - last_tick_wall_ > kStallUs) {
    const int64_t gap = now - last_tick_wall_;
    for (int64_t* t : {&last_scan_wall_, &last_state_wall_, &phase_wall_})  // (not those set since)
      if (*t > 0 && *t <= last_tick_wall_) *t = std::min(*t + gap, now);
    cb_.count("stalls", 1);
    log_once("stall", "this process did not run for " + std::to_string(gap / 1000) +
                          " ms; the device timeouts do not count that time");
  }
  last_tick_wall_ = std::max(last_tick_wall_, now);
}

void SweepController::check_timeouts(int64_t now) {
  if (state_ == SweepPhase::kIdle) return;
  auto since = [&](int64_t t) { return (now - t) * 1e-6; };
  if (!have_state_ || since(last_state_wall_) > opt_.state_timeout_s) {
    if (since(phase_wall_) > opt_.state_timeout_s)
      return fail_sweep("no PTU_STATE for " + std::to_string(opt_.state_timeout_s) + " s (PTU driver down?)");
    return;
  }
  if (state_ == SweepPhase::kMovingToStart) {
    const auto& s = last_state_;
    const bool there = std::fabs(s.pan_rad - pans_[pan_index_]) <= opt_.position_tolerance &&
                       std::fabs(s.tilt_rad - request_.tilt_init_rad) <= opt_.position_tolerance && !s.moving &&
                       s.utime > goto_wall_;
    if (!there) {
      if (since(goto_wall_) > opt_.goto_timeout_s)
        fail_sweep("the PTU did not reach the start (pan " + std::to_string(pans_[pan_index_] / kDeg) + ", tilt " +
                   std::to_string(request_.tilt_init_rad / kDeg) + " deg) in " + std::to_string(opt_.goto_timeout_s) +
                   " s");
      return;
    }
    if (last_scan_wall_ == 0 || since(last_scan_wall_) > opt_.laser_timeout_s || !(scan_period_s_ > 0))
      return fail_sweep("laser silent: no LASER_SCAN for " + std::to_string(opt_.laser_timeout_s) + " s");
    // docs/design.md §4: one revolution per tilt_inc, v = tilt_inc · f (f measured from the scan stream).
    const double v = request_.tilt_inc_rad / scan_period_s_;
    sweep_id_ = ++sweep_counter_;
    sweep_request_cmd_ = send_move(kAxisTilt, 0, request_.tilt_end_rad, v);
    state_ = SweepPhase::kSweeping;
    phase_wall_ = now;
    log_info("sweep " + std::to_string(sweep_id_) + ": tilt " + std::to_string(request_.tilt_init_rad / kDeg) + " -> " +
             std::to_string(request_.tilt_end_rad / kDeg) + " deg at " + std::to_string(v / kDeg) +
             " deg/s (f = " + std::to_string(1.0 / scan_period_s_) + " Hz)");
    publish_status(SweepPhase::kSweeping);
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
