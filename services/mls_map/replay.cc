#include "replay.h"

#include <chrono>
#include <climits>
#include <cstdio>
#include <cstdlib>
#include <ctime>
#include <lcm/lcm-cpp.hpp>
#include <tiltmap_lcm/point_cloud_t.hpp>
#include <vector>

#include "block_list.h"
#include "checkpoint.h"
#include "map_server.h"
#include "mls_grid.h"
#include "tiltmap/cpu_time.h"

namespace tiltmap::mls {
namespace {

struct Scan {
  std::vector<Beam> beams;
  int64_t sweep = -1;  // ordinal of its sweep in the log (0, 1, ...)
};

// Held out of the map: every holdout-th scan, or (by_sweep) every scan of every holdout-th sweep.
bool held_out(const Scan& scan, size_t index, int holdout, bool by_sweep) {
  if (holdout <= 1) return false;
  const int64_t k = by_sweep ? scan.sweep : static_cast<int64_t>(index);
  return k % holdout == 0;
}

double consistency(const MlsGrid& grid, const std::vector<Scan>& scans, int holdout, bool held_out_only,
                   bool by_sweep = false) {
  int64_t ok = 0, n = 0, why[4] = {0, 0, 0, 0};
  for (size_t s = 0; s < scans.size(); ++s) {
    if (held_out_only && !held_out(scans[s], s, holdout, by_sweep)) continue;
    for (const Beam& b : scans[s].beams) {
      ++n;
      const int r = static_cast<int>(grid.ray_check(b));  // indexes why[] by MlsGrid::RayCheck
      ok += r == 0;
      if (r && std::getenv("MLS_WHY_FILE") && !held_out_only) {
        static FILE* f = std::fopen(std::getenv("MLS_WHY_FILE"), "w");
        std::fprintf(f, "%d %zu %f %f %f %f %f %f\n", r, s, b.origin[0], b.origin[1], b.origin[2], b.point[0],
                     b.point[1], b.point[2]);
      }
      ++why[r & 3];
    }
  }
  if (std::getenv("MLS_WHY"))
    std::fprintf(stderr, "consistency: %lld beams, end missing %lld, traversed occupied %lld\n",
                 static_cast<long long>(n), static_cast<long long>(why[1]), static_cast<long long>(why[2]));
  return n ? static_cast<double>(ok) / static_cast<double>(n) : 0.0;
}

}  // namespace

int run_replay(const Config& config, const std::string& log_path, const std::string& out_path, int holdout) {
  const Options options = options_from_config(config);
  const std::string channel = config.get_string("points_channel", "POINTS");
  lcm::LogFile log(log_path, "r");
  if (!log.good()) {
    std::fprintf(stderr, "mls_map: cannot read log %s\n", log_path.c_str());
    return 2;
  }
  std::vector<Scan> scans;
  int64_t bad = 0, sweeps = 0, last_sweep_id = INT64_MIN;
  for (const lcm::LogEvent* e = log.readNextEvent(); e; e = log.readNextEvent()) {
    if (e->channel != channel) continue;
    tiltmap_lcm::point_cloud_t c;
    try {
      if (c.decode(e->data, 0, e->datalen) < 0) throw std::runtime_error("decode");
    } catch (const std::exception&) {
      ++bad;
      continue;
    }
    if (c.npoints < 0 || c.xyz.size() != static_cast<size_t>(c.npoints) || c.variance.size() != c.xyz.size() ||
        c.origin_index.size() != c.xyz.size() || c.origins.size() != static_cast<size_t>(c.norigins)) {
      ++bad;
      continue;
    }
    Scan s;
    if (c.sweep_id != last_sweep_id) {
      ++sweeps;
      last_sweep_id = c.sweep_id;
    }
    s.sweep = sweeps - 1;
    s.beams.reserve(static_cast<size_t>(c.npoints));
    for (int32_t k = 0; k < c.npoints; ++k) {
      const int32_t oi = c.origin_index[static_cast<size_t>(k)];
      if (oi < 0 || oi >= c.norigins) {
        ++bad;
        continue;
      }
      Beam b;
      for (int a = 0; a < 3; ++a) {
        b.origin[a] = c.origins[static_cast<size_t>(oi)][a];
        b.point[a] = c.xyz[static_cast<size_t>(k)][a];
      }
      b.variance = c.variance[static_cast<size_t>(k)];
      s.beams.push_back(b);
    }
    scans.push_back(std::move(s));
  }
  int64_t npoints = 0;
  for (const auto& s : scans) npoints += static_cast<int64_t>(s.beams.size());

  MlsGrid grid(options);
  const double t0 = tiltmap::thread_cpu_seconds();
  for (const auto& s : scans)
    for (const Beam& b : s.beams) grid.insert(b.origin, b.point, b.variance);
  const double seconds = tiltmap::thread_cpu_seconds() - t0;
  const int64_t rejected = grid.stats().rejected_nonfinite + grid.stats().rejected_variance +
                           grid.stats().rejected_bounds + grid.stats().rejected_range + grid.stats().rejected_memory;

  std::printf("mls.replay_scans: %zu scans\n", scans.size());
  std::printf("mls.replay_points: %lld points\n", static_cast<long long>(npoints));
  std::printf("mls.replay_points_rejected: %lld points\n", static_cast<long long>(rejected + bad));
  std::printf("mls.points_per_s: %.0f points/s\n", seconds > 0 ? npoints / seconds : 0.0);
  std::printf("mls.us_per_scan: %.1f us\n", scans.empty() ? 0.0 : seconds * 1e6 / scans.size());
  std::printf("mls.us_per_point: %.3f us\n", npoints ? seconds * 1e6 / npoints : 0.0);
  std::printf("mls.map_bytes: %zu bytes\n", grid.memory_bytes());
  std::printf("mls.blocks: %zu blocks\n", grid.block_count());
  std::printf("mls.cells_per_ray: %.1f cells\n", npoints ? double(grid.stats().cells_traversed) / npoints : 0.0);
  std::printf("mls.traversal_end_mismatch: %lld rays\n", static_cast<long long>(grid.stats().traversal_end_mismatch));
  std::printf("mls.ray_consistency: %.4f fraction\n", consistency(grid, scans, holdout, false));
  if (holdout > 1) {
    MlsGrid partial(options);
    for (size_t s = 0; s < scans.size(); ++s)
      if (s % static_cast<size_t>(holdout) != 0)
        for (const Beam& b : scans[s].beams) partial.insert(b.origin, b.point, b.variance);
    std::printf("mls.ray_consistency_holdout: %.4f fraction\n", consistency(partial, scans, holdout, true));
  }
  // OctoMap's protocol (Hornung et al. 2013, FR-079: every 5th 3D scan held out): whole sweeps,
  // each a 3D scan from its own pose, judged against the map of the others.
  if (holdout > 1 && sweeps >= holdout) {
    MlsGrid partial(options);
    for (size_t s = 0; s < scans.size(); ++s)
      if (!held_out(scans[s], s, holdout, true))
        for (const Beam& b : scans[s].beams) partial.insert(b.origin, b.point, b.variance);
    std::printf("mls.replay_sweeps: %lld sweeps\n", static_cast<long long>(sweeps));
    std::printf("mls.ray_consistency_holdout_sweeps: %.4f fraction\n",
                consistency(partial, scans, holdout, true, true));
  }
  std::fflush(stdout);
  if (!out_path.empty()) {
    CheckpointMeta meta{grid.stats().points_inserted, -1};
    write_file_atomically(out_path, encode_checkpoint(to_block_list(grid, nullptr), meta));
  }
  return 0;
}

}  // namespace tiltmap::mls
