// Points with per-point viewpoints from a PCD file (v0.7 and the older header-compatible v0.5/0.6):
// the columns x y z vp_x vp_y vp_z, found by name, DATA ascii or binary.  Every problem with the
// file (a malformed or inconsistent header, a missing or non-float column, truncated data, a
// non-finite value) is a PcdError naming it; nothing is read past the end of the file.
#pragma once

#include <stdexcept>
#include <string>
#include <vector>

namespace tiltmap {

struct PcdError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

struct PointWithViewpoint {
  double x, y, z;     // the point (m)
  double vx, vy, vz;  // the sensor origin of its beam (m)
};

// The points of `path` in file order.  Throws PcdError.
std::vector<PointWithViewpoint> read_pcd_with_viewpoints(const std::string& path);

// The same from the bytes of a PCD file (`name` only for the messages).
std::vector<PointWithViewpoint> parse_pcd_with_viewpoints(const std::string& bytes, const std::string& name);

}  // namespace tiltmap
