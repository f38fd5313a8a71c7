// Benchmark driver: reads an mls_snapshot_t (lcm-encoded) from a file and prints the figures
// bench/projection2d/run reports, one "name value" a line.  Every figure is the median over
// rounds of this thread's CPU time per grid; in each round the two rules (and the two whole
// stages) run one after the other, so they see the same machine.
//
//   tiltmap-projection2d-bench SNAPSHOT_FILE REPS [ROBOT_SIZE_M [STEP_HEIGHT_M [NAV_GRID_OUT]]]
//                              [--pose X Y] [--rounds N] [--rule reachable|floor]
//
//   ms_per_grid             project_into with the ground by reachability (the default rule)
//   ms_per_grid_floor       project_into with the single-level rule it replaced
//   ms_snapshot_to_grid     the whole stage: the snapshot's bytes decoded (LCM, zlib, LCM), the
//                           grid projected, NAV_GRID built (MRPT's grid, zlib) and LCM-encoded
//   ms_snapshot_to_grid_before   the same with the previous code path: tiltmap::decode_snapshot,
//                           the single-level rule, a new MRPT grid and zlib level 9
// NAV_GRID_OUT gets the message of the rule chosen (default reachable), lcm-encoded.
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <iterator>
#include <string>
#include <vector>

#include "nav_grid_codec.h"
#include "projection.h"
#include "snapshot_decoder.h"
#include "tiltmap/cpu_time.h"
#include "tiltmap/snapshot.h"
#include "tiltmap/zlib_codec.h"

namespace tp = tiltmap::projection2d;

namespace {

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v.empty() ? 0.0 : (v.size() % 2 ? v[v.size() / 2] : 0.5 * (v[v.size() / 2 - 1] + v[v.size() / 2]));
}

// The stage as it was before the ground by reachability: the common decoder, the single-level
// rule, a fresh MRPT grid per message, zlib level 9.
std::vector<uint8_t> stage_before(const std::vector<uint8_t>& bytes, tp::ProjectionParams p) {
  tiltmap_lcm::mls_snapshot_t s;
  s.decode(bytes.data(), 0, static_cast<int>(bytes.size()));
  auto map = tiltmap::decode_snapshot(s);
  p.ground = tp::GroundRule::kNominalFloor;
  tp::NavGrid g = tp::project(map, p);
  tiltmap_lcm::nav_grid_t m;
  m.utime = s.utime;
  m.snapshot_seq = s.seq;
  m.resolution_m = static_cast<float>(g.resolution_m);
  m.x_min_m = static_cast<float>(g.x_min_m);
  m.y_min_m = static_cast<float>(g.y_min_m);
  m.width = g.width;
  m.height = g.height;
  m.encoding = 1;
  std::vector<uint8_t> mrpt_bytes = tp::serialize_grid(tp::to_occupancy_grid(g));
  m.mrpt_gridmap = tiltmap::zlib_compress(mrpt_bytes.data(), mrpt_bytes.size(), 9);
  m.classes = tiltmap::zlib_compress(reinterpret_cast<const uint8_t*>(g.classes.data()), g.classes.size(), 9);
  m.n_mrpt_bytes = static_cast<int32_t>(m.mrpt_gridmap.size());
  m.n_class_bytes = static_cast<int32_t>(m.classes.size());
  std::vector<uint8_t> out(static_cast<size_t>(m.getEncodedSize()));
  m.encode(out.data(), 0, static_cast<int>(out.size()));
  return out;
}

}  // namespace

int main(int argc, char** argv) {
  std::vector<std::string> pos;
  tp::ProjectionParams p;
  int rounds = 7;
  bool floor_rule = false;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--pose" && i + 2 < argc) {
      p.has_pose = true;
      p.robot_x_m = std::atof(argv[++i]);
      p.robot_y_m = std::atof(argv[++i]);
    } else if (a == "--rounds" && i + 1 < argc) {
      rounds = std::max(1, std::atoi(argv[++i]));
    } else if (a == "--rule" && i + 1 < argc) {
      floor_rule = std::strcmp(argv[++i], "floor") == 0;
    } else {
      pos.push_back(a);
    }
  }
  if (pos.size() < 2) {
    std::fprintf(stderr,
                 "usage: tiltmap-projection2d-bench SNAPSHOT_FILE REPS [ROBOT_SIZE_M [STEP_HEIGHT_M [NAV_GRID_OUT]]] "
                 "[--pose X Y] [--rounds N] [--rule reachable|floor]\n");
    return 2;
  }
  std::ifstream f(pos[0], std::ios::binary);
  std::vector<uint8_t> bytes((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
  tiltmap_lcm::mls_snapshot_t s;
  if (s.decode(bytes.data(), 0, static_cast<int>(bytes.size())) < 0) {
    std::fprintf(stderr, "not an mls_snapshot_t: %s\n", pos[0].c_str());
    return 1;
  }
  const auto map = tiltmap::decode_snapshot(s);
  const int reps = std::max(1, std::atoi(pos[1].c_str()));
  const int per_round = std::max(1, reps / rounds);
  if (pos.size() > 2) p.robot_size_m = std::atof(pos[2].c_str());
  if (pos.size() > 3) p.step_height_m = std::atof(pos[3].c_str());
  tp::ProjectionParams floor = p;
  floor.ground = tp::GroundRule::kNominalFloor;

  tp::NavGrid g, gf;
  tp::project_into(map, p, g);  // warm: buffers sized, pages touched
  tp::project_into(map, floor, gf);
  tp::SnapshotDecoder decoder;
  tp::NavGrid gs;
  tp::NavGridEncoder encoder;
  tiltmap_lcm::nav_grid_t msg;
  std::vector<uint8_t> out_bytes;
  auto stage = [&]() {  // the whole stage as main.cc runs it
    tiltmap_lcm::mls_snapshot_t in;
    in.decode(bytes.data(), 0, static_cast<int>(bytes.size()));
    tp::project_into(decoder.decode(in), p, gs);
    encoder.encode(gs, p, in.seq, in.utime, true, msg);
    out_bytes.resize(static_cast<size_t>(msg.getEncodedSize()));
    msg.encode(out_bytes.data(), 0, static_cast<int>(out_bytes.size()));
  };
  stage();
  stage_before(bytes, p);

  auto cpu = tiltmap::thread_cpu_seconds;
  std::vector<double> reach_ms, floor_ms, wall_ms, stage_ms, before_ms;
  const int stage_reps = std::max(1, per_round / 10);
  for (int r = 0; r < rounds; ++r) {
    double c0 = cpu();
    auto w0 = std::chrono::steady_clock::now();
    for (int k = 0; k < per_round; ++k) tp::project_into(map, p, g);
    auto w1 = std::chrono::steady_clock::now();
    reach_ms.push_back((cpu() - c0) * 1e3 / per_round);
    wall_ms.push_back(std::chrono::duration<double, std::milli>(w1 - w0).count() / per_round);
    c0 = cpu();
    for (int k = 0; k < per_round; ++k) tp::project_into(map, floor, gf);
    floor_ms.push_back((cpu() - c0) * 1e3 / per_round);
    c0 = cpu();
    for (int k = 0; k < stage_reps; ++k) stage();
    stage_ms.push_back((cpu() - c0) * 1e3 / stage_reps);
    c0 = cpu();
    for (int k = 0; k < stage_reps; ++k) stage_before(bytes, p);
    before_ms.push_back((cpu() - c0) * 1e3 / stage_reps);
  }
  const tp::NavGrid& chosen = floor_rule ? gf : g;
  tiltmap_lcm::nav_grid_t out_msg;
  encoder.encode(chosen, floor_rule ? floor : p, s.seq, s.utime, true, out_msg);
  if (pos.size() > 4) {  // the message itself, lcm-encoded, for offline checks
    std::vector<uint8_t> out(static_cast<size_t>(out_msg.getEncodedSize()));
    out_msg.encode(out.data(), 0, static_cast<int>(out.size()));
    std::ofstream(pos[4], std::ios::binary).write(reinterpret_cast<const char*>(out.data()), out.size());
  }
  const auto raw = tp::serialize_grid(tp::to_occupancy_grid(g));
  std::printf("cells %d x %d blocks %d\n", g.width, g.height, map.nblocks);
  std::printf("status %s\n", tp::status_name(chosen.status));
  std::printf("ground_z %.4f\n", chosen.robot_ground_z);
  std::printf("steep_cells %d\n", chosen.steep_cells);
  std::printf("counts %d %d %d %d\n", chosen.counts[0], chosen.counts[1], chosen.counts[2], chosen.counts[3]);
  std::printf("rounds %d reps_per_round %d\n", rounds, per_round);
  std::printf("ms_per_grid %.4f\n", median(reach_ms));
  std::printf("ms_per_grid_floor %.4f\n", median(floor_ms));
  std::printf("wall_ms_per_grid %.4f\n", median(wall_ms));
  std::printf("ms_snapshot_to_grid %.4f\n", median(stage_ms));
  std::printf("ms_snapshot_to_grid_before %.4f\n", median(before_ms));
  std::printf("nav_grid_msg_bytes %d\n", out_msg.getEncodedSize());
  std::printf("mrpt_raw_bytes %zu\n", raw.size());
  std::printf("snapshot_slow_path %lld\n", static_cast<long long>(decoder.slow_path()));
  return 0;
}
