// Where a reading lands: the corrected Denavit-Hartenberg chain of docs/design.md §4, in closed form.
//
//   S = m1(H + rθ, h0) · m2(V) · m3(L, R);  world = (S[0][3] + rx, S[1][3] + ry, S[2][3])
//
// Multiplying the three matrices out symbolically (b = the 50 mm back offset, c = the 100 mm
// height of the scan centre over the tilt axis, P = H + rθ):
//   q0 = cos V (R cos L − b) − c sin V
//   x  = rx + cos P · q0 − sin P · R sin L
//   y  = ry + sin P · q0 + cos P · R sin L
//   z  = h0 + sin V (R cos L − b) + c cos V
// The sensor origin of the beam is the same with R = 0.  `naive_beam_point` keeps the three 4×4
// products (the thesis' way) as the reference the tests and the benchmark compare against.
#pragma once
#include <Eigen/Core>

namespace tiltmap::sync {

struct MountGeometry {
  double h0 = 1.0;           // m, tilt axis over the floor (robot_laser_height)
  double back = 0.050;       // m, scan centre behind the tilt axis
  double up = 0.100;         // m, scan centre above the tilt axis
  bool upside_down = false;  // laser_upside_down: negates the beam angle L
};

// Beam angle L (rad) of a (possibly fractional) step of the URG-04LX: step 384 ahead, 1024 a turn.
inline double beam_angle(double step, bool upside_down) {
  constexpr double kStep = 2.0 * 3.14159265358979323846 / 1024.0;
  double L = (step - 384.0) * kStep;
  return upside_down ? -L : L;
}

// Closed form with precomputed cos/sin; r in m.  Writes the point and, if origin != nullptr,
// the beam's origin.
inline void beam_point(const MountGeometry& m, double cP, double sP, double cV, double sV, double cL, double sL,
                       double r, double rx, double ry, double* xyz, double* origin = nullptr) {
  const double fwd = r * cL - m.back;
  const double q0 = cV * fwd - m.up * sV;
  const double lat = r * sL;
  xyz[0] = rx + cP * q0 - sP * lat;
  xyz[1] = ry + sP * q0 + cP * lat;
  xyz[2] = m.h0 + sV * fwd + m.up * cV;
  if (origin) {
    const double o0 = -cV * m.back - m.up * sV;
    origin[0] = rx + cP * o0;
    origin[1] = ry + sP * o0;
    origin[2] = m.h0 - sV * m.back + m.up * cV;
  }
}

// The same by the three DH matrices (units of the inputs: m or mm, consistently).
Eigen::Vector3d naive_beam_point(const MountGeometry& m, double pan_plus_heading, double tilt, double L, double r,
                                 double rx, double ry, Eigen::Vector3d* origin = nullptr);

}  // namespace tiltmap::sync
