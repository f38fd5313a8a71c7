#include "kinematics.h"

#include <Eigen/Dense>
#include <cmath>

namespace tiltmap::sync {

Eigen::Vector3d naive_beam_point(const MountGeometry& m, double P, double V, double L, double r, double rx, double ry,
                                 Eigen::Vector3d* origin) {
  const double b = m.back, c = m.up;
  Eigen::Matrix4d m1, m2, m3;
  // clang-format off: the matrices row by row, as written in docs/design.md §4
  m1 << std::cos(P), 0, -std::sin(P), 0,
        std::sin(P), 0, std::cos(P), 0,
        0, -1, 0, m.h0,
        0, 0, 0, 1;
  // DESIGN §4: the corrected second matrix (third row [0, 1, 0, 0], a proper rotation).
  m2 << std::cos(V), 0, -std::sin(V), -b * std::cos(V),
        -std::sin(V), 0, -std::cos(V), b * std::sin(V),
        0, 1, 0, 0,
        0, 0, 0, 1;
  m3 << std::cos(L), -std::sin(L), 0, r * std::cos(L),
        std::sin(L), std::cos(L), 0, r * std::sin(L),
        0, 0, 1, c,
        0, 0, 0, 1;
  // clang-format on
  const Eigen::Matrix4d m12 = m1 * m2;
  const Eigen::Matrix4d S = m12 * m3;
  if (origin) {
    Eigen::Matrix4d m3o = m3;
    m3o(0, 3) = 0;
    m3o(1, 3) = 0;
    const Eigen::Matrix4d So = m12 * m3o;
    *origin = Eigen::Vector3d(So(0, 3) + rx, So(1, 3) + ry, So(2, 3));
  }
  return Eigen::Vector3d(S(0, 3) + rx, S(1, 3) + ry, S(2, 3));
}

}  // namespace tiltmap::sync
