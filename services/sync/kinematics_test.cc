#include "kinematics.h"

#include <gtest/gtest.h>

#include <cmath>

#include "scan_converter.h"
#include "test_vectors.h"

namespace tiltmap::sync {
namespace {

constexpr double kDeg = M_PI / 180;

void closed_form_mm(const MountGeometry& mm_mount, double pan, double tilt, double L, double r, double* p) {
  beam_point(mm_mount, std::cos(pan), std::sin(pan), std::cos(tilt), std::sin(tilt), std::cos(L), std::sin(L), r, 0, 0,
             p);
}

TEST(Kinematics, MatchesSharedVectors) {
  auto cases = testing::load_cases("kinematics.json");
  ASSERT_GE(cases.size(), 100u) << "vectors not found in " << testing::vectors_dir();
  for (auto& c : cases) {
    MountGeometry m;  // in mm, as the vectors are
    m.h0 = c["h0_mm"][0];
    m.back = 50;
    m.up = 100;
    const double pan = c["pan_deg"][0] * kDeg, tilt = c["tilt_deg"][0] * kDeg;
    const double L = beam_angle(c["step"][0], false), r = c["range_mm"][0];
    double p[3];
    closed_form_mm(m, pan, tilt, L, r, p);
    const Eigen::Vector3d q = naive_beam_point(m, pan, tilt, L, r, 0, 0);
    for (int k = 0; k < 3; ++k) {
      EXPECT_NEAR(p[k], c["xyz_mm"][k], 1e-6) << "closed form, axis " << k << " pan " << c["pan_deg"][0] << " tilt "
                                              << c["tilt_deg"][0] << " step " << c["step"][0];
      EXPECT_NEAR(q[k], c["xyz_mm"][k], 1e-6) << "naive, axis " << k;
    }
  }
}

TEST(Kinematics, OriginIsScanCentreBehindAndAboveTiltAxis) {
  MountGeometry m;
  double p[3], o[3];
  beam_point(m, 1, 0, 1, 0, 1, 0, 2.0, 0, 0, p, o);
  EXPECT_NEAR(o[0], -0.05, 1e-12);
  EXPECT_NEAR(o[1], 0, 1e-12);
  EXPECT_NEAR(o[2], 1.1, 1e-12);
  EXPECT_NEAR(p[0], 1.95, 1e-12);  // straight ahead, 2 m from the scan centre
  EXPECT_NEAR(p[2], 1.1, 1e-12);
  // Looking down 30 degrees: the beam falls.
  beam_point(m, 1, 0, std::cos(-30 * kDeg), std::sin(-30 * kDeg), 1, 0, 2.0, 0, 0, p, o);
  EXPECT_LT(p[2], o[2] - 0.99);
  Eigen::Vector3d on;
  naive_beam_point(m, 0, -30 * kDeg, 0, 2.0, 0, 0, &on);
  for (int k = 0; k < 3; ++k) EXPECT_NEAR(on[k], o[k], 1e-12);
}

// A wall 2 m to the robot's left (y = ry + 2) is seen by the upright URG at steps above 384,
// and its points must land at +y (docs/design.md §4: the handedness correction).
TEST(Kinematics, WallOnTheLeftLandsAtPlusY) {
  MountGeometry m;
  const double rx = 1.0, ry = 3.0, heading = 0.0;
  ConverterOptions opt;
  ScanConverter conv(m, opt);
  // Step 640 = L +90 deg: straight to the left.  Range to a wall at y = ry + 2: 2 m.
  std::vector<int32_t> ranges(682, 0);
  const int i_left = 640 - 44;
  ranges[i_left] = 2000;
  AxisHistory pan, tilt;
  pan.set_rest_position(0);
  tilt.set_rest_position(0);
  PoseHistory poses(Pose2D{0, rx, ry, heading});
  ScanData scan;
  scan.start_utime = 1'000'000;
  scan.ranges_mm = ranges.data();
  scan.n = 682;
  PointBuffer out;
  ASSERT_EQ(conv.convert(scan, pan, tilt, poses, &out), ConvertStatus::kOk);
  ASSERT_EQ(out.size(), 1u);
  EXPECT_NEAR(out.xyz[1], ry + 2.0, 1e-6);
  EXPECT_NEAR(out.xyz[0], rx - 0.05, 1e-6);
  EXPECT_EQ(out.dropped_code[0], 681);
  // The robot turned left by 90 degrees: its left is now -x.
  PoseHistory turned(Pose2D{0, rx, ry, M_PI / 2});
  ASSERT_EQ(conv.convert(scan, pan, tilt, turned, &out), ConvertStatus::kOk);
  EXPECT_NEAR(out.xyz[0], rx - 2.0, 1e-6);
  // An upside-down laser sees the same wall at the mirror step (384 - 256 = 128).
  MountGeometry flipped = m;
  flipped.upside_down = true;
  ScanConverter conv_flipped(flipped, opt);
  std::vector<int32_t> r2(682, 0);
  r2[128 - 44] = 2000;
  scan.ranges_mm = r2.data();
  ASSERT_EQ(conv_flipped.convert(scan, pan, tilt, poses, &out), ConvertStatus::kOk);
  EXPECT_NEAR(out.xyz[1], ry + 2.0, 1e-6);
}

}  // namespace
}  // namespace tiltmap::sync
