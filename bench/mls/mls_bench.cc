// tiltmap-mls-bench LOG: the MLS grid (services/mls_map) and OctoMap (Debian's liboctomap,
// insertPointCloud with ray casting, the same resolution, the same points and origins) on the
// POINTS of a recorded sweep, in one program.  OctoMap runs in the fastest of its documented modes
// that gives a correct tree; both sides run once per round, three rounds at each resolution.
// Times are this thread's CPU time (other work shares the machine).  Prints `name: value unit`.
#include <octomap/octomap.h>

#include <algorithm>
#include <cstdio>
#include <ctime>
#include <iterator>
#include <lcm/lcm-cpp.hpp>
#include <map>
#include <memory>
#include <string>
#include <tiltmap_lcm/point_cloud_t.hpp>
#include <vector>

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
  double agreement;  // share of the reference tree's leaves this tree classifies the same
};

// OctoMap's documented ways of inserting a cloud (octomap::OccupancyOcTreeBase::insertPointCloud):
// every ray cast from its own origin and the inner nodes updated at once (the reference), or with
// lazy_eval (inner nodes once, by updateInnerOccupancy, at the end), with discretize (the end
// points merged per voxel before the rays are cast), or one cloud per scan from its mean origin.
struct OctoMode {
  const char* name;
  bool lazy, discretize, mean_origin;
};
constexpr OctoMode kOctoModes[] = {
    {"per_origin", false, false, false},
    {"per_origin_lazy", true, false, false},
    {"per_origin_lazy_discretize", true, true, false},
    {"scan_mean_origin_lazy", true, false, true},
    {"scan_mean_origin_lazy_discretize", true, true, true},
};
constexpr int kReferenceMode = 0;
// A mode gives a correct tree when it classifies (occupied / free) at least this share of the
// reference tree's leaves the same.
constexpr double kCorrectAgreement = 0.99;

using Clouds = std::vector<std::pair<octomap::point3d, octomap::Pointcloud>>;

Clouds octomap_clouds(const std::vector<Scan>& scans, bool mean_origin) {
  // One octomap::Pointcloud per (scan, origin), or one per scan from the mean of its origins.
  Clouds clouds;
  for (const auto& s : scans) {
    if (mean_origin) {
      if (s.beams.empty()) continue;
      double m[3] = {0, 0, 0};
      octomap::Pointcloud cloud;
      for (const auto& b : s.beams) {
        for (int a = 0; a < 3; ++a) m[a] += b.origin[a];
        cloud.push_back(b.point[0], b.point[1], b.point[2]);
      }
      const double n = static_cast<double>(s.beams.size());
      clouds.emplace_back(octomap::point3d(m[0] / n, m[1] / n, m[2] / n), std::move(cloud));
      continue;
    }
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
  return clouds;
}

std::unique_ptr<octomap::OcTree> build_octomap(const Clouds& clouds, double resolution, const OctoMode& mode,
                                               double* seconds) {
  auto tree = std::make_unique<octomap::OcTree>(resolution);
  const double t0 = tiltmap::thread_cpu_seconds();
  for (const auto& [origin, cloud] : clouds) tree->insertPointCloud(cloud, origin, -1.0, mode.lazy, mode.discretize);
  if (mode.lazy) tree->updateInnerOccupancy();
  *seconds = tiltmap::thread_cpu_seconds() - t0;
  return tree;
}

// The share of `reference`'s leaves that `tree` classifies the same way (unknown counts as differing).
double agreement(const octomap::OcTree& reference, const octomap::OcTree& tree) {
  size_t same = 0, all = 0;
  for (auto it = reference.begin_leafs(), end = reference.end_leafs(); it != end; ++it) {
    ++all;
    const octomap::OcTreeNode* n = tree.search(it.getCoordinate());
    if (n && tree.isNodeOccupied(n) == reference.isNodeOccupied(*it)) ++same;
  }
  return all ? static_cast<double>(same) / static_cast<double>(all) : 0.0;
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
  // OctoMap at its best: each of its modes once, judged against the reference tree; the fastest
  // that gives a correct tree is the baseline of every round below.
  std::vector<Clouds> clouds_of(2);
  clouds_of[0] = octomap_clouds(scans, false);
  clouds_of[1] = octomap_clouds(scans, true);
  auto pick_mode = [&](double resolution, const char* tag) {
    double ref_s = 0;
    const auto reference = build_octomap(clouds_of[0], resolution, kOctoModes[kReferenceMode], &ref_s);
    int best = kReferenceMode;
    double best_s = ref_s;
    for (int m = 0; m < static_cast<int>(std::size(kOctoModes)); ++m) {
      double dt = ref_s, agree = 1.0;
      if (m != kReferenceMode) {
        const auto tree = build_octomap(clouds_of[kOctoModes[m].mean_origin], resolution, kOctoModes[m], &dt);
        agree = agreement(*reference, *tree);
      }
      std::printf("octomap.mode_%s%s_us_per_scan: %.1f us\n", kOctoModes[m].name, tag, dt * 1e6 / ns);
      std::printf("octomap.mode_%s%s_agreement: %.4f fraction\n", kOctoModes[m].name, tag, agree);
      if (agree >= kCorrectAgreement && dt < best_s) best = m, best_s = dt;
    }
    std::printf("octomap.best_mode%s: %d index (%s)\n", tag, best, kOctoModes[best].name);
    return best;
  };
  // Interleaved rounds (MLS, then OctoMap in its best mode, one run each on the same points) so that
  // both see the same state of the machine (this VM's speed drifts by 2x over a day and with its
  // neighbours' load); the best of each, and the median of the rounds' own ratios.
  auto rounds = [&](double cell, int n, int mode, MlsResult& mls_best, OctoResult& octo_best) {
    std::vector<double> ratios;
    mls_best = {1e30, 0, 0};
    octo_best = {1e30, 0, 0, 0};
    for (int r = 0; r < n; ++r) {
      const MlsResult m = run_mls(scans, cell, ox, oy, 1);
      double dt = 0;
      const auto tree = build_octomap(clouds_of[kOctoModes[mode].mean_origin], cell, kOctoModes[mode], &dt);
      ratios.push_back(dt / m.seconds);
      if (m.seconds < mls_best.seconds) mls_best = m;
      if (dt < octo_best.seconds) {
        tree->prune();  // untimed: the memory figure is that of the tree pruned as the eager mode keeps it
        octo_best = {dt, tree->memoryUsage(), tree->getNumLeafNodes(), 0};
      }
    }
    std::sort(ratios.begin(), ratios.end());
    return ratios[ratios.size() / 2];
  };
  MlsResult mls, mls25;
  OctoResult octo, octo25;
  const double median_ratio = rounds(0.05, 3, pick_mode(0.05, ""), mls, octo);
  const double median_ratio25 = rounds(0.025, 3, pick_mode(0.025, "_25mm"), mls25, octo25);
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
