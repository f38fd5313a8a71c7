// tiltmap-mls-bench LOG: the MLS grid (services/mls_map) and OctoMap (Debian's liboctomap,
// insertPointCloud with ray casting, the same resolution, the same points and origins) on the
// POINTS of a recorded sweep, in one program.  Times are this thread's CPU time (the machine is
// shared), best of several runs for each.  Prints `name: value unit` lines.
#include <algorithm>
#include <cstdio>
#include <ctime>
#include <map>
#include <string>
#include <vector>

#include <lcm/lcm-cpp.hpp>
#include <octomap/octomap.h>
#include <tiltmap_lcm/point_cloud_t.hpp>

#include "mls_grid.h"
#include "tiltmap/cpu_time.h"

namespace {

struct Scan {
  std::vector<tiltmap::mls::Beam> beams;
};

std::vector<Scan> read_log(const std::string& path) {
  std::vector<Scan> scans;
  lcm::LogFile log(path, "r");
  if (!log.good()) return scans;
  for (const lcm::LogEvent* e = log.readNextEvent(); e; e = log.readNextEvent()) {
    if (e->channel != "POINTS") continue;
    tiltmap_lcm::point_cloud_t c;
    try {
      if (c.decode(e->data, 0, e->datalen) < 0) continue;
    } catch (...) {
      continue;
    }
    Scan s;
    for (int k = 0; k < c.npoints; ++k) {
      const int oi = c.origin_index[k];
      if (oi < 0 || oi >= c.norigins) continue;
      tiltmap::mls::Beam b;
      for (int a = 0; a < 3; ++a) {
        b.origin[a] = c.origins[oi][a];
        b.point[a] = c.xyz[k][a];
      }
      b.variance = c.variance[k];
      s.beams.push_back(b);
    }
    scans.push_back(std::move(s));
  }
  return scans;
}

struct MlsResult {
  double seconds;
  size_t bytes, blocks;
};

MlsResult run_mls(const std::vector<Scan>& scans, double cell, double ox, double oy, int repeats) {
  MlsResult best{1e30, 0, 0};
  for (int r = 0; r < repeats; ++r) {
    tiltmap::mls::Options o;
    o.cell_size_m = cell;
    o.length_of_grid = static_cast<int32_t>(20.0 / cell);
    o.width_of_grid = static_cast<int32_t>(20.0 / cell);
    o.origin_x_m = ox;
    o.origin_y_m = oy;
    tiltmap::mls::MlsGrid grid(o);
    const double t0 = tiltmap::thread_cpu_seconds();
    for (const auto& s : scans)
      for (const auto& b : s.beams) grid.insert(b.origin, b.point, b.variance);
    const double dt = tiltmap::thread_cpu_seconds() - t0;
    if (dt < best.seconds) best = {dt, grid.memory_bytes(), grid.block_count()};
  }
  return best;
}

struct OctoResult {
  double seconds;
  size_t bytes, leaves;
};

OctoResult run_octomap(const std::vector<Scan>& scans, double resolution, int repeats) {
  // One octomap::Pointcloud per (scan, origin): insertPointCloud casts every ray from the origin.
  std::vector<std::pair<octomap::point3d, octomap::Pointcloud>> clouds;
  for (const auto& s : scans) {
    std::map<std::tuple<float, float, float>, size_t> by_origin;
    for (const auto& b : s.beams) {
      auto key = std::make_tuple(b.origin[0], b.origin[1], b.origin[2]);
      auto it = by_origin.find(key);
      if (it == by_origin.end()) {
        it = by_origin.emplace(key, clouds.size()).first;
        clouds.emplace_back(octomap::point3d(b.origin[0], b.origin[1], b.origin[2]), octomap::Pointcloud());
      }
      clouds[it->second].second.push_back(b.point[0], b.point[1], b.point[2]);
    }
  }
  OctoResult best{1e30, 0, 0};
  for (int r = 0; r < repeats; ++r) {
    octomap::OcTree tree(resolution);
    const double t0 = tiltmap::thread_cpu_seconds();
    for (const auto& [origin, cloud] : clouds) tree.insertPointCloud(cloud, origin);
    const double dt = tiltmap::thread_cpu_seconds() - t0;
    if (dt < best.seconds) best = {dt, tree.memoryUsage(), tree.getNumLeafNodes()};
  }
  return best;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 2) {
    std::fprintf(stderr, "usage: tiltmap-mls-bench LOG [origin_x origin_y]\n");
    return 2;
  }
  const double ox = argc > 3 ? std::atof(argv[2]) : -8.0, oy = argc > 3 ? std::atof(argv[3]) : -7.0;
  auto scans = read_log(argv[1]);
  size_t n = 0;
  for (const auto& s : scans) n += s.beams.size();
  if (scans.empty() || n == 0) {
    std::fprintf(stderr, "mls-bench: no POINTS in %s\n", argv[1]);
    return 2;
  }
  const double ns = static_cast<double>(scans.size()), np = static_cast<double>(n);
  // Interleaved rounds (MLS, then OctoMap, on the same points) so that both see the same state of
  // the machine (this VM's speed drifts by 2x over a day and with its neighbours' load); the best
  // of each, and the median of the rounds' own ratios.
  auto rounds = [&](double cell, int n, MlsResult& mls_best, OctoResult& octo_best) {
    std::vector<double> ratios;
    mls_best = {1e30, 0, 0};
    octo_best = {1e30, 0, 0};
    for (int r = 0; r < n; ++r) {
      const MlsResult m = run_mls(scans, cell, ox, oy, 2);
      const OctoResult o = run_octomap(scans, cell, 1);
      ratios.push_back(o.seconds / m.seconds);
      if (m.seconds < mls_best.seconds) mls_best = m;
      if (o.seconds < octo_best.seconds) octo_best = o;
    }
    std::sort(ratios.begin(), ratios.end());
    return ratios[ratios.size() / 2];
  };
  MlsResult mls, mls25;
  OctoResult octo, octo25;
  const double median_ratio = rounds(0.05, 3, mls, octo);
  const double median_ratio25 = rounds(0.025, 1, mls25, octo25);
  std::printf("mls.bench_scans: %zu scans\n", scans.size());
  std::printf("mls.bench_points: %zu points\n", n);
  std::printf("mls.points_per_s: %.0f points/s\n", np / mls.seconds);
  std::printf("mls.us_per_scan: %.1f us\n", mls.seconds * 1e6 / ns);
  std::printf("mls.office_map_bytes: %zu bytes\n", mls.bytes);
  std::printf("mls.blocks: %zu blocks\n", mls.blocks);
  std::printf("mls.us_per_scan_25mm: %.1f us\n", mls25.seconds * 1e6 / ns);
  std::printf("mls.map_bytes_25mm: %zu bytes\n", mls25.bytes);
  std::printf("octomap.points_per_s: %.0f points/s\n", np / octo.seconds);
  std::printf("octomap.us_per_scan: %.1f us\n", octo.seconds * 1e6 / ns);
  std::printf("octomap.memory_bytes: %zu bytes\n", octo.bytes);
  std::printf("octomap.us_per_scan_25mm: %.1f us\n", octo25.seconds * 1e6 / ns);
  std::printf("mls.speedup_vs_octomap: %.1f x\n", octo.seconds / mls.seconds);
  std::printf("mls.speedup_vs_octomap_25mm: %.1f x\n", octo25.seconds / mls25.seconds);
  std::printf("mls.speedup_vs_octomap_median_round: %.1f x\n", median_ratio);
  std::printf("mls.speedup_vs_octomap_25mm_round: %.1f x\n", median_ratio25);
  return 0;
}
