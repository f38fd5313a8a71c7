// Benchmark driver: reads an mls_snapshot_t (lcm-encoded) from a file, projects it N times and
// prints the figures bench/projection2d/run reports.
#include <algorithm>
#include <chrono>
#include <ctime>
#include <cstdlib>
#include <cstdio>
#include <fstream>
#include <iterator>
#include <string>
#include <vector>

#include "nav_grid_codec.h"
#include "projection.h"
#include "tiltmap/cpu_time.h"
#include "tiltmap/snapshot.h"

namespace tp = tiltmap::projection2d;

int main(int argc, char** argv) {
  if (argc < 3) {
    std::fprintf(stderr, "usage: tiltmap-projection2d-bench SNAPSHOT_FILE REPS [ROBOT_SIZE_M [STEP_HEIGHT_M [NAV_GRID_OUT]]]\n");
    return 2;
  }
  std::ifstream f(argv[1], std::ios::binary);
  std::vector<uint8_t> bytes((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
  tiltmap_lcm::mls_snapshot_t s;
  if (s.decode(bytes.data(), 0, static_cast<int>(bytes.size())) < 0) {
    std::fprintf(stderr, "not an mls_snapshot_t: %s\n", argv[1]);
    return 1;
  }
  auto map = tiltmap::decode_snapshot(s);
  const int reps = std::max(1, std::atoi(argv[2]));
  tp::ProjectionParams p;
  if (argc > 3) p.robot_size_m = std::atof(argv[3]);
  if (argc > 4) p.step_height_m = std::atof(argv[4]);
  tp::NavGrid g = tp::project(map, p);
  // CPU time of this thread: the figure does not depend on what else the machine runs.
  auto cpu_s = tiltmap::thread_cpu_seconds;
  const double c0 = cpu_s();
  auto t0 = std::chrono::steady_clock::now();
  for (int r = 0; r < reps; ++r) tp::project_into(map, p, g);
  auto t1 = std::chrono::steady_clock::now();
  const double cpu_ms = (cpu_s() - c0) * 1e3 / reps;
  auto msg = tp::make_nav_grid_message(g, p, s.seq, s.utime);
  auto t2 = std::chrono::steady_clock::now();
  double ms = std::chrono::duration<double, std::milli>(t1 - t0).count() / reps;
  double encode_ms = std::chrono::duration<double, std::milli>(t2 - t1).count();
  auto raw = tp::serialize_grid(tp::to_occupancy_grid(g));
  if (argc > 5) {  // the message itself, lcm-encoded, for offline checks
    std::vector<uint8_t> out(static_cast<size_t>(msg.getEncodedSize()));
    msg.encode(out.data(), 0, static_cast<int>(out.size()));
    std::ofstream(argv[5], std::ios::binary).write(reinterpret_cast<const char*>(out.data()), out.size());
  }
  std::printf("cells %d x %d blocks %d\n", g.width, g.height, map.nblocks);
  std::printf("ms_per_grid %.4f\n", cpu_ms);
  std::printf("wall_ms_per_grid %.4f\n", ms);
  std::printf("encode_ms %.3f\n", encode_ms);
  std::printf("nav_grid_msg_bytes %d\n", msg.getEncodedSize());
  std::printf("mrpt_raw_bytes %zu\n", raw.size());
  return 0;
}
