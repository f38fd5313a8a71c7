#include "tilt_profile.h"

#include <gtest/gtest.h>

#include <cmath>

#include "axis_history.h"
#include "test_vectors.h"

namespace tiltmap::sync {
namespace {

TEST(TiltProfile, MatchesSharedVectors) {
  auto cases = testing::load_cases("tilt_profile.json");
  ASSERT_GE(cases.size(), 40u) << "vectors not found in " << testing::vectors_dir();
  for (auto& c : cases) {
    MoveParams p;
    p.from = c["init"][0];
    p.to = c["end"][0];
    p.speed = c["v"][0];
    p.base_speed = c["vb"][0];
    p.accel = c["a"][0];
    TiltProfile prof(p);
    EXPECT_NEAR(prof.position(c["tau"][0]), c["tilt"][0], 1e-6)
        << "init " << p.from << " end " << p.to << " v " << p.speed << " vb " << p.base_speed << " a " << p.accel
        << " tau " << c["tau"][0];
  }
}

// By hand: -45 -> 15 deg at 30 deg/s, base 5, accel 20 (a trapezoid):
// ta = 1.25 s, da = 5*1.25 + 10*1.5625 = 21.875, tb = 1.25 + (60 - 43.75)/30 = 1.7917 s.
TEST(TiltProfile, TrapezoidByHand) {
  TiltProfile p({-45, 15, 30, 5, 20, 0});
  EXPECT_NEAR(p.duration(), 1.25 + 16.25 / 30 + 1.25, 1e-12);
  EXPECT_NEAR(p.position(1.25), -45 + 21.875, 1e-12);
  EXPECT_NEAR(p.velocity(1.25), 30, 1e-12);
  EXPECT_NEAR(p.position(1.25 + 16.25 / 30), 15 - 21.875, 1e-12);
  EXPECT_NEAR(p.velocity(0.01), 5 + 0.2, 1e-12);  // starts at the base speed without a ramp
  EXPECT_DOUBLE_EQ(p.position(-1), -45);
  EXPECT_DOUBLE_EQ(p.position(100), 15);
}

// On the fly, faster: moving at 5 deg/s (cruise, v <= vb: no ramp) when a new command asks
// 30 deg/s to the same end.  From -40 at 5 deg/s, vb 10, a 50: jumps to 10 (within base), then
// accelerates 0.4 s over 10*0.4 + 25*0.16 = 8 deg, cruises, brakes 0.4 s over 8 deg to 15.
TEST(TiltProfile, OnTheFlySpeedUp) {
  TiltProfile p({-40, 15, 30, 10, 50, 5});
  EXPECT_NEAR(p.position(0.4), -32, 1e-12);
  EXPECT_NEAR(p.velocity(0.2), 20, 1e-12);
  const double cruise = (55 - 16) / 30.0;
  EXPECT_NEAR(p.duration(), 0.8 + cruise, 1e-12);
  EXPECT_NEAR(p.position(0.4 + cruise), 7, 1e-12);
  EXPECT_NEAR(p.position(0.6 + cruise), 15 - (10 * 0.2 + 25 * 0.04), 1e-12);
}

// On the fly, slower: cruising at 40 deg/s, new speed 20, vb 10, a 100, 30 deg to go.
// Brakes 0.2 s over 40*0.2 - 50*0.04 = 6 deg, cruises at 20, brakes 0.1 s over 1.5 deg.
TEST(TiltProfile, OnTheFlySlowDown) {
  TiltProfile p({0, 30, 20, 10, 100, 40});
  EXPECT_NEAR(p.position(0.2), 6, 1e-12);
  EXPECT_NEAR(p.velocity(0.2), 20, 1e-12);
  const double cruise = (30 - 6 - 1.5) / 20.0;
  EXPECT_NEAR(p.duration(), 0.2 + cruise + 0.1, 1e-12);
  EXPECT_NEAR(p.position(0.2 + cruise), 28.5, 1e-12);
}

// Reversal: moving at 30 deg/s towards +, a new target behind (start_speed -30 along the new
// direction), vb 10, a 100.  Brakes 0.2 s while still going the old way 30*0.2 - 50*0.04 = 4 deg
// (past `from`), then reverses from 10 deg/s: to 20 deg/s in 0.1 s over 1.5 deg...
TEST(TiltProfile, OnTheFlyReversal) {
  // from 10 to 0 (s = -1): position first grows to 14, then comes back down to 0.
  TiltProfile p({10, 0, 20, 10, 100, -30});
  EXPECT_NEAR(p.position(0.2), 14, 1e-12);
  EXPECT_NEAR(p.position(0.1), 10 + 30 * 0.1 - 50 * 0.01, 1e-12);
  EXPECT_NEAR(p.position(0.3), 14 - 1.5, 1e-12);
  // 14 deg to cover: 1.5 up, 1.5 down, 11 at 20 deg/s.
  EXPECT_NEAR(p.duration(), 0.2 + 0.1 + 11.0 / 20 + 0.1, 1e-12);
  EXPECT_NEAR(p.position(p.duration() - 0.05), 10 * 0.05 + 50 * 0.0025, 1e-12);
}

// Triangle from a moving start: 10 deg/s (= vb), v 100, a 100, 4 deg: vm^2 = 400 + 100 -> vm = 22.36.
TEST(TiltProfile, TriangleFromRestAndMoving) {
  TiltProfile rest({0, 4, 100, 10, 100, 0});
  TiltProfile moving({0, 4, 100, 10, 100, 10});
  EXPECT_NEAR(rest.duration(), moving.duration(), 1e-12);
  const double vm = std::sqrt(100 * 4 + 100.0);
  EXPECT_NEAR(rest.duration(), 2 * (vm - 10) / 100, 1e-12);
  EXPECT_NEAR(rest.position(rest.duration() / 2), 2, 1e-12);
}

// Too close to brake: 50 deg/s with 1 deg left, vb 5, a 100 (braking needs 12.4 deg).
TEST(TiltProfile, TooCloseToBrakeStopsAtTarget) {
  TiltProfile p({0, 1, 50, 5, 100, 50});
  EXPECT_GT(p.duration(), 0.0);
  EXPECT_LT(p.duration(), 1.0 / 45);
  EXPECT_DOUBLE_EQ(p.position(p.duration()), 1);
  EXPECT_LT(p.position(p.duration() * 0.999), 1);
}

TEST(AxisHistory, MoveReplacedInItsMiddle) {
  AxisHistory h;
  h.set_rest_position(-45);
  AxisMove first{1'000'000, 1, TiltProfile({-45, 15, 5, 10, 50, 0})};
  h.add_move(first);
  // 2 s in (at -35 deg, 5 deg/s), replaced by a move to 15 at 30 deg/s.
  AxisMove second{3'000'000, 2, TiltProfile({-35, 15, 30, 10, 50, 5})};
  h.add_move(second);
  EXPECT_DOUBLE_EQ(h.position(0, 0.5), -45);            // before the first move: at rest
  EXPECT_NEAR(h.position(1'000'000, 1.0), -40, 1e-12);  // first move
  EXPECT_NEAR(h.position(3'000'000, 0.4), -27, 1e-12);  // second: -35 + 8
  AxisHistory::Cursor c(h, 900'000);
  EXPECT_DOUBLE_EQ(c.position(0.05), -45);
  EXPECT_NEAR(c.position(1.1), -40, 1e-12);
  EXPECT_NEAR(c.position(2.1), -35, 1e-12);
  EXPECT_NEAR(c.position(2.5), -27, 1e-12);
  EXPECT_DOUBLE_EQ(c.position(100), 15);
  EXPECT_TRUE(h.moving_during(2'000'000, 2'100'000));
  EXPECT_FALSE(h.moving_during(0, 900'000));
  EXPECT_FALSE(h.moving_during(10'000'000, 11'000'000));
}

}  // namespace
}  // namespace tiltmap::sync

namespace tiltmap::sync {
namespace {

// The scan fast path: a quadratic over a window must equal position() wherever it is offered.
TEST(TiltProfile, QuadraticOverWindowsMatchesPosition) {
  TiltProfile p({-45, 15, 30, 5, 20, 0});
  int offered = 0, refused = 0;
  for (double a = -0.3; a < p.duration() + 0.3; a += 0.0173) {
    double c[3];
    if (!p.quadratic_over(a, a + 0.1, c)) {
      ++refused;
      continue;
    }
    ++offered;
    for (double u = 0; u <= 0.1; u += 0.01) EXPECT_NEAR(c[0] + u * (c[1] + u * c[2]), p.position(a + u), 1e-9) << a;
  }
  EXPECT_GT(offered, 100);
  EXPECT_GT(refused, 10);  // windows across a change of phase and over the start and the end
  AxisHistory h;
  h.set_rest_position(-45);
  h.add_move(AxisMove{1'000'000, 1, p});
  double c[3];
  ASSERT_TRUE(h.quadratic_over(2'000'000, 0.1, c));
  EXPECT_NEAR(c[0], p.position(1.0), 1e-12);
  EXPECT_FALSE(h.quadratic_over(950'000, 0.1, c));  // the move starts inside
  ASSERT_TRUE(h.quadratic_over(0, 0.1, c));
  EXPECT_EQ(c[0], -45);
  EXPECT_EQ(c[1], 0);
}

}  // namespace
}  // namespace tiltmap::sync

namespace tiltmap::sync {
namespace {

// The same mid-move model in both languages: sync's C++ against the PTU driver's Python, on random
// moves changed in their middle.
TEST(TiltProfile, MatchesThePtuDriversSharedModel) {
  std::ifstream probe("tests/data/sync_profile_midmove.json");
  ASSERT_TRUE(probe.good()) << "run from the repository root";
  auto cases = testing::load_cases_from("tests/data/sync_profile_midmove.json");
  ASSERT_GE(cases.size(), 290u);
  for (auto& c : cases) {
    TiltProfile p({c["from"][0], c["to"][0], c["v"][0], c["vb"][0], c["a"][0], c["u0"][0]});
    EXPECT_NEAR(p.duration(), c["duration"][0], 1e-9);
    EXPECT_NEAR(p.position(c["tau"][0]), c["pos"][0], 1e-9)
        << "from " << c["from"][0] << " to " << c["to"][0] << " v " << c["v"][0] << " vb " << c["vb"][0] << " a "
        << c["a"][0] << " u0 " << c["u0"][0] << " tau " << c["tau"][0];
  }
}

}  // namespace
}  // namespace tiltmap::sync
