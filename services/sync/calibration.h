// A calibration of the rig (docs/calibration.md): how the real mount deviates from the drawing,
// as `tiltmap calibrate` estimates it, applied by sync on top of the DH chain of kinematics.h.
//
//   V' = V(t + laser_time_offset) + tilt_zero + effective_tilt_zero     (the tilt the reading saw)
//   P' = P(t + laser_time_offset) + pan_zero
//   head point h = (−b + dx, dy, c + dz) + R · (R_range cos L, R_range sin L, 0),
//       R = Rz(yaw)·Ry(pitch)·Rx(roll) (laser_rpy_deg: the laser's turn about its scan centre)
//   x' = cos V'·h_x − sin V'·h_z,  z' = sin V'·h_x + cos V'·h_z
//   world = (rx + cos P'·x' − sin P'·h_y,  ry + sin P'·x' + cos P'·h_y,  h0 + z')
//
// With every value zero this is exactly beam_point().  The same equations are
// tiltmap.calibrate.place() in Python (which the estimate is made with).
#pragma once
#include <Eigen/Core>
#include <stdexcept>
#include <string>

#include "kinematics.h"

namespace tiltmap::sync {

struct CalibrationError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

struct Calibration {
  Eigen::Matrix3d rotation = Eigen::Matrix3d::Identity();  // the laser's axes in the head frame
  Eigen::Vector3d rpy = Eigen::Vector3d::Zero();           // rad, what `rotation` was made from
  Eigen::Vector3d offset = Eigen::Vector3d::Zero();        // m, the scan centre from its nominal place
  double tilt_zero = 0;                                    // rad: tilt_zero_deg + effective_tilt_zero_deg
  double pan_zero = 0;                                     // rad
  double time_offset_s = 0;                                // s: a reading is taken this long after its stamped instant
  std::string source;                                      // the file it came from ("" = none)

  bool identity() const {
    return rotation == Eigen::Matrix3d::Identity() && offset.isZero(0) && tilt_zero == 0 && pan_zero == 0 &&
           time_offset_s == 0;
  }
  bool geometric_identity() const { return rotation == Eigen::Matrix3d::Identity() && offset.isZero(0); }
  // One line for logs and the heartbeat's detail.
  std::string describe() const;
};

// Reads and checks a calibration file.  Throws CalibrationError naming the file and what is wrong
// with it: not readable, not JSON, a field of the wrong shape, a value that is not finite or is
// beyond what a mounting error can be (docs/calibration.md: 50 mm, 5°, 100 ms), an unknown key.
// Nothing is returned unless the whole file is good: a calibration is never applied in part.
Calibration load_calibration(const std::string& path);
// The same from the file's text (`origin` names it in messages).
Calibration parse_calibration(const std::string& text, const std::string& origin);

// The calibrated chain (the equations above) with V' and P' already applied (cos/sin given).
inline void calibrated_beam_point(const MountGeometry& m, const Calibration& cal, double cP, double sP, double cV,
                                  double sV, double cL, double sL, double r, double rx, double ry, double* xyz,
                                  double* origin = nullptr) {
  const Eigen::Vector3d o(-m.back + cal.offset.x(), cal.offset.y(), m.up + cal.offset.z());
  const Eigen::Vector3d h = o + r * (cal.rotation.col(0) * cL + cal.rotation.col(1) * sL);
  const double x = cV * h.x() - sV * h.z();
  xyz[0] = rx + cP * x - sP * h.y();
  xyz[1] = ry + sP * x + cP * h.y();
  xyz[2] = m.h0 + sV * h.x() + cV * h.z();
  if (origin) {
    const double ox = cV * o.x() - sV * o.z();
    origin[0] = rx + cP * ox - sP * o.y();
    origin[1] = ry + sP * ox + cP * o.y();
    origin[2] = m.h0 + sV * o.x() + cV * o.z();
  }
}

}  // namespace tiltmap::sync
