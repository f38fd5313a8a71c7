#include "calibration.h"

#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cmath>

namespace tiltmap::sync {
namespace {

constexpr double kDeg = M_PI / 180;

// The calibrated chain written as plain rotations (the scene's way): the head turned by P about
// z and tilted up by V about its y axis; in it the scan centre and the laser turned by R.
Eigen::Vector3d by_rotations(const MountGeometry& m, const Calibration& cal, double P, double V, double L, double r) {
  const Eigen::Matrix3d head =
      (Eigen::AngleAxisd(P, Eigen::Vector3d::UnitZ()) * Eigen::AngleAxisd(-V, Eigen::Vector3d::UnitY()))
          .toRotationMatrix();
  const Eigen::Vector3d centre = Eigen::Vector3d(-m.back, 0, m.up) + cal.offset;
  return Eigen::Vector3d(0, 0, m.h0) +
         head * (centre + cal.rotation * Eigen::Vector3d(r * std::cos(L), r * std::sin(L), 0));
}

void calibrated(const MountGeometry& m, const Calibration& cal, double P, double V, double L, double r, double* p,
                double* o) {
  calibrated_beam_point(m, cal, std::cos(P), std::sin(P), std::cos(V), std::sin(V), std::cos(L), std::sin(L), r, 0, 0,
                        p, o);
}

TEST(Calibration, IdentityIsTheNominalChain) {
  MountGeometry m;
  Calibration cal;
  EXPECT_TRUE(cal.identity());
  for (double V : {-0.7, -0.1, 0.0, 0.3})
    for (double L : {-2.0, -0.5, 0.0, 1.0, 2.0}) {
      double p[3], o[3], q[3], qo[3];
      calibrated(m, cal, 0.4, V, L, 3.2, p, o);
      beam_point(m, std::cos(0.4), std::sin(0.4), std::cos(V), std::sin(V), std::cos(L), std::sin(L), 3.2, 0, 0, q, qo);
      for (int k = 0; k < 3; ++k) {
        EXPECT_NEAR(p[k], q[k], 1e-12);
        EXPECT_NEAR(o[k], qo[k], 1e-12);
      }
    }
}

TEST(Calibration, ClosedFormMatchesPlainRotations) {
  MountGeometry m;
  const Calibration cal = parse_calibration(
      R"({"laser_offset_mm": {"value": [7, -4, 12]}, "laser_rpy_deg": {"value": [1.5, -0.8, 2.0]}})", "<test>");
  EXPECT_FALSE(cal.geometric_identity());
  for (double P : {-1.0, 0.0, 2.0})
    for (double V : {-0.7, 0.0, 0.25})
      for (double L : {-2.0, 0.0, 1.2}) {
        double p[3], o[3];
        calibrated(m, cal, P, V, L, 4.0, p, o);
        const Eigen::Vector3d want = by_rotations(m, cal, P, V, L, 4.0), want_o = by_rotations(m, cal, P, V, L, 0.0);
        for (int k = 0; k < 3; ++k) {
          EXPECT_NEAR(p[k], want[k], 1e-12);
          EXPECT_NEAR(o[k], want_o[k], 1e-12);
        }
      }
}

TEST(Calibration, ReadsWhatCalibrateWrites) {
  const Calibration cal = parse_calibration(R"({
    "laser_rpy_deg": {"value": [0.4, 0.0, -1.2], "sigma": [0.01, null, 0.02]},
    "effective_tilt_zero_deg": {"value": 0.3, "sigma": 0.01},
    "tilt_zero_deg": {"value": 0.1, "sigma": null},
    "pan_zero_deg": {"value": 0.0, "sigma": null},
    "laser_offset_mm": {"value": [1, 2, 3], "sigma": [null, null, null]},
    "laser_time_offset_ms": {"value": -12.5, "sigma": 0.3},
    "undetermined": ["laser_rpy_deg[1]", "pan_zero_deg"],
    "figures": {"rms_point_to_plane_mm": {"before": 30.1, "after": 12.0}}, "notes": [], "source": "x"
  })",
                                            "<test>");
  EXPECT_NEAR(cal.tilt_zero, 0.4 * kDeg, 1e-15);
  EXPECT_NEAR(cal.time_offset_s, -0.0125, 1e-15);
  EXPECT_NEAR(cal.offset.z(), 0.003, 1e-15);
  EXPECT_NEAR(cal.rpy[2], -1.2 * kDeg, 1e-15);
}

void expect_refused(const std::string& text, const std::string& words) {
  try {
    parse_calibration(text, "cal.json");
    ADD_FAILURE() << "accepted: " << text;
  } catch (const CalibrationError& e) {
    EXPECT_NE(std::string(e.what()).find(words), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("cal.json"), std::string::npos) << e.what();
  }
}

TEST(Calibration, RefusesBadFiles) {
  expect_refused("", "not valid JSON");
  expect_refused("{\"laser_rpy_deg\": {\"value\": [1, 2", "not valid JSON");
  expect_refused("[1, 2]", "top level");
  expect_refused(R"({"laser_rpy_deg": {"value": [30, 0, 0]}})", "beyond");
  expect_refused(R"({"laser_offset_mm": {"value": [0, 0, 120]}})", "beyond");
  expect_refused(R"({"laser_time_offset_ms": {"value": 1e3}})", "beyond");
  expect_refused(R"({"laser_rpy_deg": {"value": [1, 2]}})", "list of 3");
  expect_refused(R"({"laser_rpy_deg": [1, 2, 3]})", "object with a");
  expect_refused(R"({"tilt_zero_deg": {"value": "0.3"}})", "a number");
  expect_refused(R"({"tilt_zero_deg": {"value": 1e999}})", "not finite");
  expect_refused(R"({"tilt_zer_deg": {"value": 0.1}})", "unknown key");
  expect_refused(R"({"tilt_zero_deg": {"value": 0.1}, "tilt_zero_deg": {"value": 0.2}})", "duplicate");
  EXPECT_THROW(load_calibration("/nonexistent/calibration.json"), CalibrationError);
}

}  // namespace
}  // namespace tiltmap::sync
