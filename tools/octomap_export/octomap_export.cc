// tiltmap-octomap-export [--resolution M] [--max-range M] IN.pcd OUT.bt
//
// An OctoMap binary tree (OcTree::writeBinary, what octovis opens) of a PCD with per-point
// viewpoints (x y z vp_x vp_y vp_z: a run's points.pcd).  Consecutive points with the same viewpoint
// are one scan: one insertPointCloud from that origin, so every point is a ray that carves free
// space up to it and marks its own voxel occupied.  OctoMap's fast documented path: lazy_eval
// (inner nodes left stale during the inserts), one updateInnerOccupancy() at the end.
//
// Exit codes: 0 written; 2 bad arguments or bad input (a malformed, truncated or inconsistent PCD,
// missing fields, non-finite values, points outside the tree's key range), with one line saying
// what; 1 the output could not be written.
#include <octomap/octomap.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <exception>
#include <string>
#include <vector>

#include "pcd_points.h"

namespace {

constexpr const char* kUsage =
    "usage: tiltmap-octomap-export [--resolution M] [--max-range M] IN.pcd OUT.bt\n"
    "  IN.pcd      PCD (ascii or binary) with fields x y z vp_x vp_y vp_z (m)\n"
    "  OUT.bt      OctoMap binary tree (written to OUT.bt.tmp, then renamed)\n"
    "  --resolution M   voxel size in metres (default 0.05, the MLS map's cell size)\n"
    "  --max-range M    beams longer than M are inserted up to M as free space only\n"
    "                   (default: the longest beam of the data, so every point counts)\n";

struct Usage {
  std::string message;
};

double positive(const char* flag, const char* text) {
  char* end = nullptr;
  const double v = std::strtod(text, &end);
  if (end == text || *end != '\0' || !std::isfinite(v) || v <= 0)
    throw Usage{std::string(flag) + " needs a positive number of metres, not '" + text + "'"};
  return v;
}

int run(int argc, char** argv) {
  double resolution = 0.05, max_range = -1;
  std::vector<std::string> files;
  for (int k = 1; k < argc; ++k) {
    const std::string a = argv[k];
    if (a == "-h" || a == "--help") {
      std::fputs(kUsage, stdout);
      return 0;
    } else if (a == "--resolution" || a == "--max-range") {
      if (k + 1 >= argc) throw Usage{a + " needs a value"};
      (a == "--resolution" ? resolution : max_range) = positive(a.c_str(), argv[++k]);
    } else if (!a.empty() && a[0] == '-') {
      throw Usage{"unknown option " + a};
    } else {
      files.push_back(a);
    }
  }
  if (files.size() != 2) throw Usage{"needs IN.pcd and OUT.bt"};
  // OctoMap keys are 16 bits per axis: below ~1 mm the tree covers too little to be useful.
  if (resolution < 0.001) throw Usage{"--resolution below 1 mm"};
  const std::string& in = files[0];
  const std::string& out = files[1];

  const auto points = tiltmap::read_pcd_with_viewpoints(in);

  octomap::OcTree tree(resolution);
  // every point and origin must have a key (|coordinate| < 32768 voxels): OctoMap would skip
  // the others with a message per point
  double longest = 0;
  for (size_t k = 0; k < points.size(); ++k) {
    const auto& p = points[k];
    octomap::OcTreeKey key;
    if (!tree.coordToKeyChecked(p.x, p.y, p.z, key) || !tree.coordToKeyChecked(p.vx, p.vy, p.vz, key)) {
      std::fprintf(stderr,
                   "tiltmap-octomap-export: %s: point %zu (%g %g %g from %g %g %g) is outside the "
                   "tree's range at %g m resolution\n",
                   in.c_str(), k, p.x, p.y, p.z, p.vx, p.vy, p.vz, resolution);
      return 2;
    }
    longest = std::max(longest, std::hypot(p.x - p.vx, p.y - p.vy, p.z - p.vz));
  }
  // The data's longest beam, one voxel longer so float rounding in OctoMap's own length test never
  // turns the farthest point into a free-only ray.
  const double range = max_range > 0 ? max_range : longest + resolution;

  size_t scans = 0;
  octomap::Pointcloud cloud;
  for (size_t k = 0; k < points.size();) {
    const auto& o = points[k];
    cloud.clear();
    size_t e = k;
    for (; e < points.size() && points[e].vx == o.vx && points[e].vy == o.vy && points[e].vz == o.vz; ++e)
      cloud.push_back(static_cast<float>(points[e].x), static_cast<float>(points[e].y),
                      static_cast<float>(points[e].z));
    tree.insertPointCloud(cloud, octomap::point3d(o.vx, o.vy, o.vz), range, /*lazy_eval=*/true);
    ++scans;
    k = e;
  }
  tree.updateInnerOccupancy();

  const std::string tmp = out + ".tmp";
  if (!tree.writeBinary(tmp) || std::rename(tmp.c_str(), out.c_str()) != 0) {
    std::fprintf(stderr, "tiltmap-octomap-export: cannot write %s: %s\n", out.c_str(), std::strerror(errno));
    std::remove(tmp.c_str());
    return 1;
  }
  size_t occupied = 0;
  for (auto it = tree.begin_leafs(), end = tree.end_leafs(); it != end; ++it)
    if (tree.isNodeOccupied(*it)) ++occupied;
  std::printf(
      "tiltmap-octomap-export: %zu points, %zu scans, resolution %g m, max range %g m: "
      "%zu leaves (%zu occupied) -> %s\n",
      points.size(), scans, resolution, range, tree.getNumLeafNodes(), occupied, out.c_str());
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  try {
    return run(argc, argv);
  } catch (const Usage& u) {
    std::fprintf(stderr, "tiltmap-octomap-export: %s\n%s", u.message.c_str(), kUsage);
    return 2;
  } catch (const tiltmap::PcdError& e) {
    std::fprintf(stderr, "tiltmap-octomap-export: %s\n", e.what());
    return 2;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "tiltmap-octomap-export: %s\n", e.what());
    return 1;
  }
}
