#include "scan_queue.h"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <limits>
#include <map>
#include <string>
#include <vector>

namespace tiltmap::sync {
namespace {

constexpr double kDeg = M_PI / 180;
constexpr int64_t kT = 1'000'000'000;  // an arbitrary start of bus time (µs)

// A full scan (steps 44..725) starting at `start` (µs), published at its end.
LaserScan make_scan(int64_t seq, int64_t start, int32_t range_mm = 1500) {
  LaserScan s;
  s.seq = seq;
  s.start_utime = start;
  s.utime = start + 100'000;
  s.period_s = 0.1f;
  s.first_step = 44;
  s.last_step = 725;
  s.cluster = 1;
  s.nranges = 682;
  s.ranges_mm.assign(682, range_mm);
  return s;
}

PtuState at_rest(int64_t utime, double pan, double tilt) {
  PtuState s;
  s.utime = utime;
  s.connected = true;
  s.pan_rad = pan;
  s.tilt_rad = tilt;
  return s;
}

// The tilt from -45 to 15 deg at 5 deg/s (below its base speed: constant speed, 12 s).
PtuMotion tilt_move(int64_t seq, int64_t t0, int64_t request_id = 0) {
  PtuMotion m;
  m.utime = t0 + 2'000;
  m.seq = seq;
  m.request_id = request_id;
  m.axis = kAxisTilt;
  m.t0_utime = t0;
  m.from_rad = -45 * kDeg;
  m.to_rad = 15 * kDeg;
  m.speed_rad_s = 5 * kDeg;
  m.base_speed_rad_s = 10 * kDeg;
  m.accel_rad_s2 = 50 * kDeg;
  return m;
}

struct Placed {
  int64_t seq, start, end, arrival;
  std::vector<float> xyz;
};

struct QueueFixture {
  std::map<std::string, int64_t> counters;
  std::vector<Placed> placed;
  ScanQueueOptions options;
  ScanQueue queue;
  explicit QueueFixture(ScanQueueOptions o = {})
      : options(o),
        queue(
            MountGeometry{}, ConverterOptions{}, Pose2D{}, o,
            [this](const std::string& c, int64_t n) { counters[c] += n; },
            [this](const PlacedScan& p) {
              EXPECT_EQ(p.points.size(), p.scan.ranges_mm.size());
              placed.push_back(Placed{p.scan.seq, p.scan.start_utime, p.end_utime, p.arrival, p.points.xyz});
            }) {}
  int64_t counter(const std::string& c) const {
    auto it = counters.find(c);
    return it == counters.end() ? 0 : it->second;
  }
};

// The points a converter gives for `scan` with these histories (what the queue must have used).
std::vector<float> reference_points(const LaserScan& s, const AxisHistory& pan, const AxisHistory& tilt) {
  ScanConverter converter(MountGeometry{}, ConverterOptions{});
  ScanData d;
  d.start_utime = s.start_utime;
  d.timing = ScanTiming{s.period_s, s.first_step, s.cluster};
  d.ranges_mm = s.ranges_mm.data();
  d.n = s.nranges;
  PointBuffer out;
  EXPECT_EQ(converter.convert(d, pan, tilt, PoseHistory(Pose2D{}), &out), ConvertStatus::kOk);
  return out.xyz;
}

TEST(ScanQueue, ReleasesInOrderOnceThePtuIsKnown) {
  QueueFixture f;
  // Before any PTU_STATE or PTU_MOTION the axes' positions are unknown: the scans wait.
  for (int k = 0; k < 3; ++k) {
    ASSERT_TRUE(f.queue.add_scan(make_scan(10 + k, kT + k * 100'000), 100 + k));
    f.queue.release();
  }
  EXPECT_TRUE(f.placed.empty());
  EXPECT_EQ(f.queue.size(), 3u);
  ASSERT_TRUE(f.queue.add_state(at_rest(kT + 300'000, 0.0, -10 * kDeg)));
  f.queue.release();
  ASSERT_EQ(f.placed.size(), 3u);
  for (int k = 0; k < 3; ++k) {
    EXPECT_EQ(f.placed[k].seq, 10 + k);
    EXPECT_EQ(f.placed[k].start, kT + k * 100'000);
    EXPECT_EQ(f.placed[k].end, kT + k * 100'000 + 100'000);
    EXPECT_EQ(f.placed[k].arrival, 100 + k);
  }
  EXPECT_TRUE(f.queue.empty());
  // At rest, a later scan leaves at once.
  ASSERT_TRUE(f.queue.add_scan(make_scan(13, kT + 400'000), 0));
  f.queue.release();
  EXPECT_EQ(f.placed.size(), 4u);
  EXPECT_EQ(f.counter("scans_unplaced"), 0);
  EXPECT_EQ(f.counter("scans_wait_timeout"), 0);
}

TEST(ScanQueue, ScanAfterACommandWaitsForItsMotion) {
  QueueFixture f;
  ASSERT_TRUE(f.queue.add_state(at_rest(kT, 0.0, -45 * kDeg)));
  // Someone commands the tilt at kT + 50 ms; the move itself starts at kT + 80 ms.
  f.queue.add_command(PtuCommand{kT + 50'000, 77, PtuCommand::Kind::kMove});
  EXPECT_EQ(f.queue.pending_commands(), 1u);
  const LaserScan scan = make_scan(1, kT + 20'000);
  ASSERT_TRUE(f.queue.add_scan(scan, 0));
  f.queue.release();
  EXPECT_TRUE(f.placed.empty()) << "the command may start a move inside the scan";
  // Its PTU_MOTION covers the scan: placed with the move.
  const AxisMove* move = f.queue.add_motion(tilt_move(1, kT + 80'000, 77));
  ASSERT_NE(move, nullptr);
  EXPECT_EQ(move->request_id, 77);
  EXPECT_NEAR(move->end_utime(), kT + 80'000 + 12'000'000, 1);
  EXPECT_EQ(f.queue.pending_commands(), 0u);
  f.queue.release();
  ASSERT_EQ(f.placed.size(), 1u);
  AxisHistory pan, tilt;
  pan.set_rest_position(0.0);
  tilt.set_rest_position(-45 * kDeg);
  tilt.add_move(*move);
  EXPECT_EQ(f.placed[0].xyz, reference_points(scan, pan, tilt));
  // A command refused on ERRORS stops blocking as well.
  f.queue.add_command(PtuCommand{kT + 150'000, 78, PtuCommand::Kind::kMove});
  ASSERT_TRUE(f.queue.add_scan(make_scan(2, kT + 120'000), 0));
  f.queue.release();
  EXPECT_EQ(f.placed.size(), 1u);
  f.queue.command_refused(78);
  f.queue.release();
  EXPECT_EQ(f.placed.size(), 2u);
  // A scan that ended before the command does not wait for it.
  f.queue.add_command(PtuCommand{kT + 500'000, 79, PtuCommand::Kind::kMove});
  ASSERT_TRUE(f.queue.add_scan(make_scan(3, kT + 220'000), 0));
  f.queue.release();
  EXPECT_EQ(f.placed.size(), 3u);
}

TEST(ScanQueue, OnlyCommandsThatCanMoveTheAxesBlock) {
  QueueFixture f;
  ASSERT_TRUE(f.queue.add_state(at_rest(kT, 0.0, -45 * kDeg)));
  f.queue.add_command(PtuCommand{kT, 1, PtuCommand::Kind::kOther});     // e.g. an acceleration
  f.queue.add_command(PtuCommand{kT, 2, PtuCommand::Kind::kSetSpeed});  // nothing moving
  f.queue.add_command(PtuCommand{kT, 0, PtuCommand::Kind::kMove});      // no id: no reply to wait for
  EXPECT_EQ(f.queue.pending_commands(), 0u);
  ASSERT_NE(f.queue.add_motion(tilt_move(1, kT + 10'000)), nullptr);
  f.queue.add_command(PtuCommand{kT + 1'000'000, 3, PtuCommand::Kind::kSetSpeed});  // during the move
  EXPECT_EQ(f.queue.pending_commands(), 1u);
}

TEST(ScanQueue, AnUnansweredCommandStopsBlockingAfterItsTimeout) {
  QueueFixture f;  // command_timeout_s = wait_timeout_s = 0.5
  ASSERT_TRUE(f.queue.add_state(at_rest(kT, 0.0, -45 * kDeg)));
  f.queue.add_command(PtuCommand{kT + 50'000, 5, PtuCommand::Kind::kMove});
  for (int k = 0; k < 6; ++k) {
    ASSERT_TRUE(f.queue.add_scan(make_scan(k, kT + k * 100'000), 0));
    f.queue.release();
  }
  // Bus time kT + 600 ms: the command is 0.55 s old.
  ASSERT_EQ(f.counter("commands_unanswered"), 1);
  ASSERT_EQ(f.placed.size(), 6u);
  for (int k = 0; k < 6; ++k) EXPECT_EQ(f.placed[k].seq, k);
  // The one at the head when the command expired waited for it; those behind it did not.
  EXPECT_EQ(f.counter("scans_wait_timeout"), 1);
}

TEST(ScanQueue, ScansThatCanNeverBePlacedAreDroppedAndCounted) {
  QueueFixture f;
  // No PTU_STATE ever: each scan waits wait_timeout_s (0.5 s) of bus time after its end, then is
  // dropped.  Scan k ends at kT + (k + 1)·100 ms; after scan 9 the bus time is kT + 1 s.
  for (int k = 0; k < 10; ++k) {
    ASSERT_TRUE(f.queue.add_scan(make_scan(k, kT + k * 100'000), 0));
    f.queue.release();
  }
  EXPECT_TRUE(f.placed.empty());
  EXPECT_EQ(f.counter("scans_unplaced"), 4);  // scans 0..3
  EXPECT_EQ(f.queue.size(), 6u);
  EXPECT_EQ(f.counter("scans_queue_overflow"), 0);

  // A full queue drops its oldest waiting scan.
  ScanQueueOptions o;
  o.max_queued_scans = 4;
  QueueFixture g(o);
  g.queue.add_command(PtuCommand{kT, 9, PtuCommand::Kind::kMove});
  ASSERT_TRUE(g.queue.add_state(at_rest(kT, 0.0, 0.0)));
  for (int k = 0; k < 3; ++k) {
    ASSERT_TRUE(g.queue.add_scan(make_scan(k, kT + k * 10'000 - 50'000), 0));
    g.queue.release();
  }
  ASSERT_EQ(g.queue.size(), 3u);
  // (the pending command keeps them; the bus time stays inside its timeout)
  ASSERT_TRUE(g.queue.add_scan(make_scan(3, kT + 30'000 - 50'000), 0));
  ASSERT_TRUE(g.queue.add_scan(make_scan(4, kT + 40'000 - 50'000), 0));
  EXPECT_EQ(g.counter("scans_queue_overflow"), 1);
  EXPECT_EQ(g.queue.size(), 4u);
  g.queue.command_refused(9);
  g.queue.release();
  ASSERT_EQ(g.placed.size(), 4u);
  EXPECT_EQ(g.placed.front().seq, 1);

  // Too old: a scan starting no later than the previous one; a move before the previous move.
  ASSERT_FALSE(g.queue.add_scan(make_scan(5, kT - 50'000), 0));
  EXPECT_EQ(g.counter("rejected_time_backwards"), 1);
  ASSERT_NE(g.queue.add_motion(tilt_move(1, kT + 100'000)), nullptr);
  EXPECT_EQ(g.queue.add_motion(tilt_move(2, kT + 99'999)), nullptr);
  EXPECT_EQ(g.counter("rejected_time_backwards"), 2);
  // A pose before the previous one.
  ASSERT_TRUE(g.queue.add_pose(Pose2D{kT, 1.0, 2.0, 0.0}));
  EXPECT_FALSE(g.queue.add_pose(Pose2D{kT - 1, 1.0, 2.0, 0.0}));
  EXPECT_EQ(g.counter("rejected_time_backwards"), 3);
  EXPECT_TRUE(g.queue.empty());
}

TEST(ScanQueue, AScanOfAPtuMovingWithNoMotionKnownIsNotPlaced) {
  QueueFixture f;
  PtuState s = at_rest(kT, 0.0, -10 * kDeg);
  s.moving = true;
  s.tilt_steps = 100;
  s.tilt_target_steps = 900;
  ASSERT_TRUE(f.queue.add_state(s));
  ASSERT_TRUE(f.queue.add_scan(make_scan(1, kT + 10'000), 0));
  f.queue.release();
  EXPECT_TRUE(f.placed.empty());
  EXPECT_TRUE(f.queue.empty());
  EXPECT_EQ(f.counter("scans_unplaced_moving"), 1);
}

TEST(ScanQueue, GarbageIsCountedNotFatal) {
  QueueFixture f;
  const double nan = std::numeric_limits<double>::quiet_NaN();
  // Scans: a NaN period, a start an hour from its utime, a length that does not match its steps,
  // a lying cluster.
  LaserScan s = make_scan(1, kT);
  s.period_s = std::numeric_limits<float>::quiet_NaN();
  EXPECT_FALSE(f.queue.add_scan(s, 0));
  s = make_scan(2, kT);
  s.start_utime -= int64_t{3600} * 1'000'000;
  EXPECT_FALSE(f.queue.add_scan(s, 0));
  s = make_scan(3, kT);
  s.last_step = 500;
  EXPECT_FALSE(f.queue.add_scan(s, 0));
  s = make_scan(4, kT);
  s.cluster = 0;
  EXPECT_FALSE(f.queue.add_scan(s, 0));
  s = make_scan(5, kT);
  s.ranges_mm.pop_back();
  EXPECT_FALSE(f.queue.add_scan(s, 0));
  // States, poses and moves with NaN; moves with a bad axis, speed or acceleration, or a t0 far
  // from their own utime.
  EXPECT_FALSE(f.queue.add_state(at_rest(kT, nan, 0.0)));
  EXPECT_FALSE(f.queue.add_pose(Pose2D{kT, nan, 0.0, 0.0}));
  EXPECT_FALSE(f.queue.add_pose(Pose2D{kT, 0.0, 0.0, std::numeric_limits<double>::infinity()}));
  PtuMotion m = tilt_move(1, kT);
  m.to_rad = nan;
  EXPECT_EQ(f.queue.add_motion(m), nullptr);
  m = tilt_move(2, kT);
  m.axis = 5;
  EXPECT_EQ(f.queue.add_motion(m), nullptr);
  m = tilt_move(3, kT);
  m.speed_rad_s = 0;
  EXPECT_EQ(f.queue.add_motion(m), nullptr);
  m = tilt_move(4, kT);
  m.speed_rad_s = 20 * kDeg;
  m.accel_rad_s2 = 0;
  EXPECT_EQ(f.queue.add_motion(m), nullptr);
  m = tilt_move(5, kT);
  m.utime = m.t0_utime + 3'000'000;
  EXPECT_EQ(f.queue.add_motion(m), nullptr);
  EXPECT_EQ(f.counter("rejected_period"), 1);
  EXPECT_EQ(f.counter("rejected_time_jump"), 2);
  EXPECT_EQ(f.counter("rejected_length"), 3);
  EXPECT_EQ(f.counter("rejected_nan"), 4);
  EXPECT_EQ(f.counter("rejected_axis"), 1);
  EXPECT_EQ(f.counter("rejected_speed"), 1);
  EXPECT_EQ(f.counter("rejected_accel"), 1);
  EXPECT_EQ(f.counter("motions_in"), 0);
  // None of it went in: the queue, the bus time and the histories are as before.
  EXPECT_TRUE(f.queue.empty());
  EXPECT_EQ(f.queue.bus_time(), 0);
  // A command with a garbage time does not block for ever: its age (in double, no overflow) is
  // past the timeout at once.
  f.queue.add_command(PtuCommand{std::numeric_limits<int64_t>::min(), 6, PtuCommand::Kind::kMove});
  // And it still serves: a good state and scan give points.
  ASSERT_TRUE(f.queue.add_state(at_rest(kT, 0.0, -10 * kDeg)));
  ASSERT_TRUE(f.queue.add_scan(make_scan(10, kT + 100'000), 0));
  f.queue.release();
  ASSERT_EQ(f.placed.size(), 1u);
  EXPECT_EQ(f.placed[0].seq, 10);
  EXPECT_EQ(f.counter("commands_unanswered"), 1);
}

}  // namespace
}  // namespace tiltmap::sync
