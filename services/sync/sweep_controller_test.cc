#include "sweep_controller.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <cstdint>
#include <cstdio>
#include <fstream>
#include <limits>
#include <map>
#include <string>
#include <vector>

namespace tiltmap::sync {
namespace {

constexpr double kDeg = M_PI / 180;

struct SweepFixture {
  int64_t now = 1'000'000'000'000;  // the fake wall clock (µs)
  std::vector<PtuMove> moves;
  std::vector<SweepStatus> statuses;
  std::map<std::string, int64_t> counters;
  SweepOptions options;
  SweepController sweep;

  explicit SweepFixture(SweepOptions o = defaults())
      : options(o),
        sweep(o, SweepController::Callbacks{[this](const PtuMove& m) { moves.push_back(m); },
                                            [this](const SweepStatus& s) { statuses.push_back(s); },
                                            [this](const std::string& c, int64_t n) { counters[c] += n; },
                                            [this] { return now; }}) {}
  static SweepOptions defaults() {
    SweepOptions o;
    o.command_id_base = int64_t{1} << 40;
    return o;
  }
  int64_t counter(const std::string& c) const {
    auto it = counters.find(c);
    return it == counters.end() ? 0 : it->second;
  }
  // The process's tick: the queue's release would come between the halves.
  void tick() {
    sweep.note_tick(now);
    sweep.check_timeouts(now);
  }
  // The laser runs at 10 Hz and the PTU reports where it is.
  void devices(double pan, double tilt, bool moving) {
    sweep.on_scan(0.1);
    PtuState s;
    s.utime = now;
    s.connected = true;
    s.moving = moving;
    s.pan_rad = pan;
    s.tilt_rad = tilt;
    sweep.on_state(s);
  }
  // The tilt's move for `cmd`, as the queue records it: from the start at cmd's speed.
  AxisMove tilt_move(const PtuMove& cmd, double from, int64_t t0) const {
    return AxisMove{t0, cmd.request_id, TiltProfile({from, cmd.tilt, cmd.tilt_speed_rad_s, 10 * kDeg, 50 * kDeg, 0})};
  }
};

SweepRequest request(int64_t id, std::vector<double> pans = {}) {
  SweepRequest r;
  r.request_id = id;
  r.sender = "test";
  r.pans_rad = std::move(pans);
  r.tilt_init_rad = -45 * kDeg;
  r.tilt_end_rad = 15 * kDeg;
  r.tilt_inc_rad = 0.5 * kDeg;
  return r;
}

// Drives pan `pan` of a request from MOVING_TO_START through its tilt move's start; returns that move.
AxisMove reach_start_and_start_tilting(SweepFixture& f, double pan) {
  EXPECT_EQ(f.sweep.phase(), SweepPhase::kMovingToStart);
  const PtuMove go = f.moves.back();
  EXPECT_EQ(go.axes, kAxisPan | kAxisTilt);
  EXPECT_DOUBLE_EQ(go.pan, pan);
  EXPECT_DOUBLE_EQ(go.tilt, -45 * kDeg);
  EXPECT_DOUBLE_EQ(go.pan_speed_rad_s, f.options.goto_speed);
  EXPECT_DOUBLE_EQ(go.tilt_speed_rad_s, f.options.goto_speed);
  // On the way: still moving, not there yet.
  f.now += 500'000;
  f.devices(pan / 2, -20 * kDeg, true);
  f.tick();
  EXPECT_EQ(f.sweep.phase(), SweepPhase::kMovingToStart);
  // There and stopped: the tilt alone to the end, at tilt_inc per revolution.
  f.now += 500'000;
  f.devices(pan, -45 * kDeg + 0.1 * kDeg, false);
  f.tick();
  EXPECT_EQ(f.sweep.phase(), SweepPhase::kSweeping);
  const PtuMove tilt = f.moves.back();
  EXPECT_EQ(tilt.axes, kAxisTilt);
  EXPECT_DOUBLE_EQ(tilt.tilt, 15 * kDeg);
  EXPECT_NEAR(tilt.tilt_speed_rad_s, 5 * kDeg, 1e-12);  // 0.5 deg per 0.1 s
  EXPECT_EQ(tilt.pan_speed_rad_s, 0);
  EXPECT_GT(tilt.request_id, go.request_id);
  // Its PTU_MOTION: the move started 50 ms after the command.
  const AxisMove move = f.tilt_move(tilt, -45 * kDeg, f.now + 50'000);
  f.sweep.on_motion(kAxisTilt, move);
  return move;
}

TEST(SweepController, ASweepFromItsRequestToDone) {
  SweepFixture f;
  f.devices(0, 0, false);
  f.sweep.on_request(request(7));
  ASSERT_EQ(f.moves.size(), 1u);
  EXPECT_EQ(f.moves[0].request_id, (int64_t{1} << 40) + 1);
  ASSERT_EQ(f.statuses.size(), 1u);
  EXPECT_EQ(f.statuses[0].state, SweepPhase::kMovingToStart);
  EXPECT_EQ(f.statuses[0].request_id, 7);
  EXPECT_EQ(f.statuses[0].sweep_id, -1);
  EXPECT_EQ(f.statuses[0].npans, 1);
  EXPECT_EQ(f.counter("sweep_requests"), 1);

  const AxisMove move = reach_start_and_start_tilting(f, 0.0);
  EXPECT_EQ(f.statuses.back().state, SweepPhase::kSweeping);
  EXPECT_EQ(f.statuses.back().sweep_id, 1);
  // The scans inside the move carry the sweep's id; those before it none.
  const int64_t t0 = move.t0_utime, end = move.end_utime();
  EXPECT_NEAR(end - t0, 12'000'000, 1);
  EXPECT_EQ(f.sweep.sweep_id_for(t0 - 200'000, t0 - 100'000), -1);
  EXPECT_EQ(f.sweep.sweep_id_for(t0 - 50'000, t0 + 50'000), 1);
  EXPECT_EQ(f.sweep.sweep_id_for(end - 50'000, end + 50'000), 1);

  // Scans placed: progress, one status each.
  size_t n = f.statuses.size();
  f.sweep.scan_placed(-1, t0 - 100'000);  // outside the sweep: nothing
  EXPECT_EQ(f.statuses.size(), n);
  for (int k = 1; k <= 3; ++k) {
    f.now += 100'000;
    f.sweep.on_scan(0.1);
    f.sweep.scan_placed(1, t0 + k * 3'000'000);
    f.tick();
    ASSERT_EQ(f.statuses.size(), n + k);
    EXPECT_EQ(f.statuses.back().state, SweepPhase::kSweeping);
    EXPECT_EQ(f.statuses.back().scans, k);
    EXPECT_NEAR(f.statuses.back().progress, k * 0.25, 1e-6);
  }
  // The scan that reaches the move's end ends the request.
  f.sweep.scan_placed(1, end + 10'000);
  EXPECT_EQ(f.statuses.back().state, SweepPhase::kDone);
  EXPECT_EQ(f.statuses.back().progress, 1.0f);
  EXPECT_EQ(f.statuses.back().scans, 4);
  EXPECT_EQ(f.sweep.phase(), SweepPhase::kIdle);
  EXPECT_EQ(f.counter("sweeps_done"), 1);
  EXPECT_EQ(f.counter("sweeps_failed"), 0);
  EXPECT_EQ(f.moves.size(), 2u);
  // Idle: no timeouts judged, no more commands.
  f.now += 60'000'000;
  f.tick();
  EXPECT_EQ(f.moves.size(), 2u);
  EXPECT_EQ(f.statuses.back().state, SweepPhase::kDone);
}

TEST(SweepController, TwoPansOneAfterTheOther) {
  SweepFixture f;
  f.devices(0, 0, false);
  f.sweep.on_request(request(8, {0.0, 90 * kDeg}));
  EXPECT_EQ(f.statuses.back().npans, 2);
  AxisMove move = reach_start_and_start_tilting(f, 0.0);
  f.sweep.scan_placed(1, move.end_utime());
  // The first pan done: SWEEPING at progress 1/2, then on to the second pan's start.
  ASSERT_GE(f.statuses.size(), 2u);
  EXPECT_EQ(f.statuses[f.statuses.size() - 2].state, SweepPhase::kSweeping);
  EXPECT_NEAR(f.statuses[f.statuses.size() - 2].progress, 0.5, 1e-6);
  EXPECT_EQ(f.statuses.back().state, SweepPhase::kMovingToStart);
  EXPECT_EQ(f.statuses.back().pan_index, 1);
  EXPECT_EQ(f.counter("sweeps_done"), 1);
  move = reach_start_and_start_tilting(f, 90 * kDeg);
  EXPECT_EQ(f.statuses.back().sweep_id, 2);
  EXPECT_EQ(f.sweep.sweep_id_for(move.t0_utime, move.t0_utime + 100'000), 2);
  f.sweep.scan_placed(2, move.end_utime());
  EXPECT_EQ(f.statuses.back().state, SweepPhase::kDone);
  EXPECT_EQ(f.statuses.back().pan_index, 1);
  EXPECT_EQ(f.counter("sweeps_done"), 2);
}

TEST(SweepController, StoppedMidSweepByTheDevices) {
  // The PTU refuses the tilt move after it started it (e.g. halted): FAILED with its reason; the
  // scans placed after that do not count for it.
  {
    SweepFixture f;
    f.devices(0, 0, false);
    f.sweep.on_request(request(9));
    const AxisMove move = reach_start_and_start_tilting(f, 0.0);
    f.sweep.scan_placed(1, move.t0_utime + 1'000'000);
    f.sweep.on_error(0, "ptu_driver", "not ours");  // no request id: not a reply
    f.sweep.on_error(12345, "ptu_driver", "someone else's command");
    EXPECT_EQ(f.sweep.phase(), SweepPhase::kSweeping);
    f.sweep.on_error(move.request_id, "ptu_driver", "halted");
    EXPECT_EQ(f.sweep.phase(), SweepPhase::kIdle);
    EXPECT_EQ(f.statuses.back().state, SweepPhase::kFailed);
    EXPECT_EQ(f.statuses.back().message, "PTU refused the command (ptu_driver: halted)");
    EXPECT_EQ(f.statuses.back().request_id, 9);
    EXPECT_EQ(f.statuses.back().scans, 1);
    EXPECT_EQ(f.counter("sweeps_failed"), 1);
    const size_t n = f.statuses.size();
    f.sweep.scan_placed(1, move.t0_utime + 2'000'000);
    EXPECT_EQ(f.statuses.size(), n);
    // Idle again: a new request starts.
    f.sweep.on_request(request(10));
    EXPECT_EQ(f.sweep.phase(), SweepPhase::kMovingToStart);
  }
  // The laser falls silent mid-sweep.
  {
    SweepFixture f;
    f.devices(0, 0, false);
    f.sweep.on_request(request(11));
    reach_start_and_start_tilting(f, 0.0);
    for (int k = 0; k < 14; ++k) {  // the PTU keeps reporting, every 0.1 s for 1.4 s
      f.now += 100'000;
      PtuState s;
      s.utime = f.now;
      s.connected = true;
      s.moving = true;
      f.sweep.on_state(s);
      f.tick();
    }
    EXPECT_EQ(f.sweep.phase(), SweepPhase::kSweeping);
    f.now += 200'000;
    f.tick();
    EXPECT_EQ(f.sweep.phase(), SweepPhase::kIdle);
    EXPECT_EQ(f.statuses.back().state, SweepPhase::kFailed);
    EXPECT_NE(f.statuses.back().message.find("laser silent"), std::string::npos);
  }
  // A stall of this process is not the devices' silence: the timeouts do not count it.
  {
    SweepFixture f;
    f.devices(0, 0, false);
    f.sweep.on_request(request(12));
    reach_start_and_start_tilting(f, 0.0);
    f.tick();
    f.now += 5'000'000;  // the process did not run for 5 s
    f.tick();
    EXPECT_EQ(f.counter("stalls"), 1);
    EXPECT_EQ(f.sweep.phase(), SweepPhase::kSweeping);
  }
}

TEST(SweepController, BadRequestsAreRefusedWithACounter) {
  SweepFixture f;
  f.devices(0, 0, false);
  const double nan = std::numeric_limits<double>::quiet_NaN();
  SweepRequest r = request(1);
  r.tilt_inc_rad = 0;
  f.sweep.on_request(r);
  r = request(2);
  r.tilt_inc_rad = 11 * kDeg;
  f.sweep.on_request(r);
  r = request(3, {0.0, nan});
  f.sweep.on_request(r);
  r = request(4);
  r.tilt_end_rad = nan;
  f.sweep.on_request(r);
  r = request(5);
  r.tilt_end_rad = r.tilt_init_rad;
  f.sweep.on_request(r);
  EXPECT_EQ(f.counter("rejected_sweep"), 5);
  EXPECT_EQ(f.counter("sweep_requests"), 0);
  EXPECT_TRUE(f.moves.empty());
  ASSERT_EQ(f.statuses.size(), 5u);
  for (int k = 0; k < 5; ++k) {
    EXPECT_EQ(f.statuses[k].request_id, k + 1);
    EXPECT_EQ(f.statuses[k].state, SweepPhase::kFailed);
    EXPECT_EQ(f.statuses[k].sweep_id, -1);
  }
  EXPECT_EQ(f.statuses[0].message, "tilt_inc must be in (0, 10] degrees");
  EXPECT_EQ(f.statuses[2].message, "a pan is not a finite number");
  EXPECT_EQ(f.statuses[2].npans, 2);
  EXPECT_EQ(f.statuses[4].message, "tilt_init equals tilt_end");
  EXPECT_EQ(f.sweep.phase(), SweepPhase::kIdle);

  // Busy: another request is refused; the one under way sent again is ignored.
  f.sweep.on_request(request(6));
  EXPECT_EQ(f.sweep.phase(), SweepPhase::kMovingToStart);
  const size_t n = f.statuses.size();
  f.sweep.on_request(request(6));
  EXPECT_EQ(f.statuses.size(), n);
  EXPECT_EQ(f.counter("sweep_requests_repeated"), 1);
  f.sweep.on_request(request(7));
  EXPECT_EQ(f.statuses.back().request_id, 7);
  EXPECT_EQ(f.statuses.back().state, SweepPhase::kFailed);
  EXPECT_EQ(f.statuses.back().message, "busy with request 6");
  EXPECT_EQ(f.counter("rejected_sweep"), 6);
  EXPECT_EQ(f.sweep.phase(), SweepPhase::kMovingToStart);
}

TEST(SweepController, AStartThatIsNeverReachedFails) {
  SweepFixture f;
  f.devices(0, 0, false);
  f.sweep.on_request(request(1));
  for (int k = 0; k < 310; ++k) {  // the PTU reports, still at rest where it was, for 31 s
    f.now += 100'000;
    f.devices(0, 0, false);
    f.tick();
  }
  EXPECT_EQ(f.statuses.back().state, SweepPhase::kFailed);
  EXPECT_NE(f.statuses.back().message.find("did not reach the start"), std::string::npos);
}

TEST(SweepController, ARequestLostToARestartIsReportedFailed) {
  SweepOptions o = SweepFixture::defaults();
  o.sweep_state_file = testing::TempDir() + "sweep_controller_test." + std::to_string(getpid()) + ".state";
  std::remove(o.sweep_state_file.c_str());
  {
    SweepFixture f(o);
    f.devices(0, 0, false);
    f.sweep.on_request(request(21));
    std::ifstream in(o.sweep_state_file);
    std::string line;
    ASSERT_TRUE(std::getline(in, line));
    EXPECT_EQ(line, "21 -1 test");
    // (the process dies here)
  }
  SweepFixture g(o);
  g.sweep.report_lost_sweep();
  ASSERT_EQ(g.statuses.size(), 1u);
  EXPECT_EQ(g.statuses[0].request_id, 21);
  EXPECT_EQ(g.statuses[0].state, SweepPhase::kFailed);
  EXPECT_NE(g.statuses[0].message.find("sync restarted mid-sweep"), std::string::npos);
  EXPECT_EQ(g.counter("sweeps_lost_to_restart"), 1);
  EXPECT_FALSE(std::ifstream(o.sweep_state_file).good());
  // A request that ends removes its file.
  g.devices(0, 0, false);
  g.sweep.on_request(request(22));
  EXPECT_TRUE(std::ifstream(o.sweep_state_file).good());
  g.sweep.on_request(request(23));  // refused: busy (the file stays, for 22)
  EXPECT_TRUE(std::ifstream(o.sweep_state_file).good());
  std::remove(o.sweep_state_file.c_str());
}

}  // namespace
}  // namespace tiltmap::sync
