#include "scan_converter.h"

#include <gtest/gtest.h>

#include <cmath>

namespace tiltmap::sync {
namespace {

constexpr double kDeg = M_PI / 180;

struct Fixture {
  AxisHistory pan, tilt;
  PoseHistory poses{Pose2D{0, 2.0, 3.0, 0.0}};
  std::vector<int32_t> ranges = std::vector<int32_t>(682, 3000);
  ScanData scan;
  Fixture() {
    pan.set_rest_position(0);
    tilt.set_rest_position(-45 * kDeg);
    // The default sweep: -45 -> 15 deg at 5 deg/s (below the base speed), t0 = 1 s.
    tilt.add_move(AxisMove{1'000'000, 1, TiltProfile({-45 * kDeg, 15 * kDeg, 5 * kDeg, 10 * kDeg, 50 * kDeg, 0})});
    scan.start_utime = 3'000'000;  // 2 s into the move
    scan.ranges_mm = ranges.data();
    scan.n = 682;
  }
};

TEST(ScanTiming, ReadingTimes) {
  ScanTiming t;
  EXPECT_DOUBLE_EQ(t.dt(0), 44 * 0.1 / 1024);
  EXPECT_DOUBLE_EQ(t.dt(681), 725 * 0.1 / 1024);
  ScanTiming c{0.1, 44, 3};
  EXPECT_DOUBLE_EQ(c.centre_step(0), 45);
  EXPECT_DOUBLE_EQ(c.centre_step(2), 51);
}

// Algorithm 3: each reading has the tilt of its own instant; algorithm 2 the tilt at step 0.
TEST(ScanConverter, PerBeamTiltFollowsTheMove) {
  Fixture f;
  ConverterOptions o3;
  o3.origin_tolerance_m = 1e-4;  // the origin moves 0.69 mm over this scan
  ScanConverter alg3(MountGeometry{}, o3);
  PointBuffer out;
  ASSERT_EQ(alg3.convert(f.scan, f.pan, f.tilt, f.poses, &out), ConvertStatus::kOk);
  ASSERT_EQ(out.size(), 682u);
  for (int i : {0, 340, 681}) {
    const double dt = (44 + i) * 0.1 / 1024;
    const double V = (-45 + 5 * (2.0 + dt)) * kDeg;
    const double L = (44 + i - 384) * 2 * M_PI / 1024;
    const Eigen::Vector3d ref = naive_beam_point(MountGeometry{}, 0, V, L, 3.0, 2.0, 3.0);
    for (int k = 0; k < 3; ++k) EXPECT_NEAR(out.xyz[3 * i + k], ref[k], 2e-6) << i;
    EXPECT_NEAR(out.dt[i], dt, 1e-7);
    EXPECT_FLOAT_EQ(out.variance[i], 0.03f * 0.03f);
  }
  // The sensor origin moves with the tilt over the scan: several origins, each within 0.1 mm.
  EXPECT_GT(out.norigins(), 1u);
  EXPECT_EQ(out.origin_index.front(), 0);
  EXPECT_EQ(out.origin_index.back(), static_cast<int>(out.norigins()) - 1);

  ConverterOptions o2;
  o2.algorithm = Algorithm::kPerRevolution;
  ScanConverter alg2(MountGeometry{}, o2);
  PointBuffer out2;
  ASSERT_EQ(alg2.convert(f.scan, f.pan, f.tilt, f.poses, &out2), ConvertStatus::kOk);
  EXPECT_EQ(out2.norigins(), 1u);
  // Straight ahead (step 384): the tilt moved 5 deg/s * 37.5 ms = 0.1875 deg since step 0, which
  // moves a point 2.95 m ahead of the tilt axis by 9.7 mm.
  const int i = 340;
  double d2 = 0;
  for (int k = 0; k < 3; ++k) d2 += std::pow(out.xyz[3 * i + k] - out2.xyz[3 * i + k], 2);
  EXPECT_NEAR(std::sqrt(d2), std::hypot(3.0 - 0.05, 0.1) * 5 * kDeg * (384 * 0.1 / 1024), 0.05e-3);
}

TEST(ScanConverter, FastEqualsNaive) {
  Fixture f;
  // A move that changes on the fly inside the scan, and a robot that drives and turns.
  f.pan.add_move(AxisMove{3'020'000, 2, TiltProfile({0, 1.0, 2.0, 0.2, 4.0, 0})});
  f.poses.add(Pose2D{2'900'000, 2.0, 3.0, 0.1});
  f.poses.add(Pose2D{3'200'000, 2.3, 3.1, 0.4});
  for (int i = 0; i < 682; ++i) f.ranges[i] = 200 + (i * 37) % 5000;
  ScanConverter conv(MountGeometry{}, ConverterOptions{});
  PointBuffer fast, naive;
  ASSERT_EQ(conv.convert(f.scan, f.pan, f.tilt, f.poses, &fast), ConvertStatus::kOk);
  ASSERT_EQ(conv.convert(f.scan, f.pan, f.tilt, f.poses, &naive, true), ConvertStatus::kOk);
  ASSERT_EQ(fast.size(), naive.size());
  double worst = 0;
  for (size_t k = 0; k < fast.xyz.size(); ++k) worst = std::max(worst, (double)std::fabs(fast.xyz[k] - naive.xyz[k]));
  EXPECT_LT(worst, 2e-6);
  EXPECT_EQ(fast.origin_index, naive.origin_index);
}

TEST(ScanConverter, RobotPoseInterpolatedPerBeam) {
  Fixture f;
  f.tilt = AxisHistory();
  f.tilt.set_rest_position(0);
  // Driving forward at 1 m/s during the scan: a reading 50 ms after another is 5 cm further.
  f.poses.add(Pose2D{3'000'000, 2.0, 3.0, 0.0, 1.0});
  f.poses.add(Pose2D{3'100'000, 2.1, 3.0, 0.0, 1.0});
  ScanConverter conv(MountGeometry{}, ConverterOptions{});
  PointBuffer out;
  ASSERT_EQ(conv.convert(f.scan, f.pan, f.tilt, f.poses, &out), ConvertStatus::kOk);
  const int i = 340;  // step 384: straight ahead, at dt = 37.5 ms
  EXPECT_NEAR(out.xyz[3 * i], 2.0 + 1.0 * 384 * 0.1 / 1024 - 0.05 + 3.0, 1e-5);
}

TEST(ScanConverter, ErrorCodesDroppedPerCode) {
  Fixture f;
  f.ranges[0] = 0;
  f.ranges[1] = 7;
  f.ranges[2] = 7;
  f.ranges[3] = 19;
  f.ranges[4] = -5;
  f.ranges[5] = 6000;
  f.ranges[6] = 20;
  ScanConverter conv(MountGeometry{}, ConverterOptions{});
  PointBuffer out;
  ASSERT_EQ(conv.convert(f.scan, f.pan, f.tilt, f.poses, &out), ConvertStatus::kOk);
  EXPECT_EQ(out.size(), 682u - 6);
  EXPECT_EQ(out.dropped_code[0], 1);
  EXPECT_EQ(out.dropped_code[7], 2);
  EXPECT_EQ(out.dropped_code[19], 1);
  EXPECT_EQ(out.dropped_invalid, 1);
  EXPECT_EQ(out.dropped_far, 1);
  EXPECT_FLOAT_EQ(out.variance[0], 1e-4f);  // 20 mm: sigma 10 mm
}

TEST(ScanConverter, StopAndGoRefusesMovingScans) {
  Fixture f;
  ConverterOptions o1;
  o1.algorithm = Algorithm::kStopAndGo;
  ScanConverter conv(MountGeometry{}, o1);
  PointBuffer out;
  EXPECT_EQ(conv.convert(f.scan, f.pan, f.tilt, f.poses, &out), ConvertStatus::kMoving);
  f.scan.start_utime = 20'000'000;  // after the move
  ASSERT_EQ(conv.convert(f.scan, f.pan, f.tilt, f.poses, &out), ConvertStatus::kOk);
  EXPECT_EQ(out.size(), 682u);
  AxisHistory unknown;
  EXPECT_EQ(conv.convert(f.scan, f.pan, unknown, f.poses, &out), ConvertStatus::kUnknownAxes);
}

}  // namespace
}  // namespace tiltmap::sync
