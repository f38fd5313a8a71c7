// A small analytic room for tests: floor z = 0, a wall x = 3, a table top z = 0.75 over
// x 1.5..2.2, y 0.5..1.5, seen from a sensor at (0.5, 1.0, 1.1) sweeping its tilt.
#pragma once
#include <cmath>
#include <vector>

#include "mls_grid.h"

namespace tiltmap::mls::test_room {

inline std::vector<Beam> room_beams(int scans = 120, int per_scan = 120) {
  std::vector<Beam> out;
  const float ox = 0.5f, oy = 1.0f, oz = 1.1f;
  for (int s = 0; s < scans; ++s) {
    const double tilt = -0.9 + 0.9 * s / scans;  // rad, looking down to level
    for (int k = 0; k < per_scan; ++k) {
      const double az = -1.0 + 2.0 * k / per_scan;
      const double dx = std::cos(tilt) * std::cos(az), dy = std::cos(tilt) * std::sin(az), dz = std::sin(tilt);
      double t = 1e9;
      if (dz < 0) t = std::min(t, -oz / dz);
      if (dx > 0) t = std::min(t, (3.0 - ox) / dx);
      if (dz < 0) {
        const double tt = (0.75 - oz) / dz;
        const double x = ox + tt * dx, y = oy + tt * dy;
        if (x >= 1.5 && x <= 2.2 && y >= 0.5 && y <= 1.5) t = std::min(t, tt);
      }
      if (t > 5.6) continue;
      Beam b;
      b.origin[0] = ox;
      b.origin[1] = oy;
      b.origin[2] = oz;
      b.point[0] = static_cast<float>(ox + t * dx);
      b.point[1] = static_cast<float>(oy + t * dy);
      b.point[2] = static_cast<float>(oz + t * dz);
      const double sigma = std::max(0.01, 0.01 * t);
      b.variance = static_cast<float>(sigma * sigma);
      out.push_back(b);
    }
  }
  return out;
}

}  // namespace tiltmap::mls::test_room
