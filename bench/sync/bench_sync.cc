// sync's conversion speed: a recorded sweep (lcm-logger file) converted scan by scan, the fast
// way (closed-form DH, cos/sin of L per step, tracked cos/sin of pan and tilt) and the naive way
// (three 4×4 products and six library trig calls per beam) in the same run.
//   tiltmap-sync-bench LOG [seconds per variant]
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <ctime>
#include <lcm/lcm-cpp.hpp>
#include <string>
#include <tiltmap_lcm/laser_scan_t.hpp>
#include <tiltmap_lcm/pose2d_t.hpp>
#include <tiltmap_lcm/ptu_motion_t.hpp>
#include <tiltmap_lcm/ptu_state_t.hpp>
#include <vector>

#include "scan_converter.h"
#include "tiltmap/cpu_time.h"

using namespace tiltmap::sync;

int main(int argc, char** argv) {
  if (argc < 2) {
    std::fprintf(stderr, "usage: %s LOG [seconds]\n", argv[0]);
    return 2;
  }
  const double seconds = argc > 2 ? std::atof(argv[2]) : 1.0;
  lcm::LogFile log(argv[1], "r");
  if (!log.good()) {
    std::fprintf(stderr, "cannot read %s\n", argv[1]);
    return 2;
  }
  AxisHistory pan, tilt;
  PoseHistory poses(Pose2D{});
  std::vector<tiltmap_lcm::laser_scan_t> scans;
  while (const lcm::LogEvent* ev = log.readNextEvent()) {
    const std::string ch = ev->channel;
    if (ch == "LASER_SCAN") {
      tiltmap_lcm::laser_scan_t m;
      if (m.decode(ev->data, 0, ev->datalen) >= 0) scans.push_back(m);
    } else if (ch == "PTU_MOTION") {
      tiltmap_lcm::ptu_motion_t m;
      if (m.decode(ev->data, 0, ev->datalen) < 0) continue;
      MoveParams p{m.from_rad, m.to_rad, m.speed_rad_s, m.base_speed_rad_s, m.accel_rad_s2, m.start_speed_rad_s};
      (m.axis == 1 ? pan : tilt).add_move(AxisMove{m.t0_utime, m.request_id, TiltProfile(p)});
    } else if (ch == "PTU_STATE") {
      tiltmap_lcm::ptu_state_t m;
      if (m.decode(ev->data, 0, ev->datalen) < 0) continue;
      if (pan.empty()) pan.set_rest_position(m.pan_rad);
      if (tilt.empty()) tilt.set_rest_position(m.tilt_rad);
    } else if (ch == "ROBOT_POSE") {
      tiltmap_lcm::pose2d_t m;
      if (m.decode(ev->data, 0, ev->datalen) >= 0) poses.add(Pose2D{m.utime, m.x, m.y, m.theta, m.vx, m.vy, m.omega});
    }
  }
  if (scans.empty()) {
    std::fprintf(stderr, "no LASER_SCAN in %s\n", argv[1]);
    return 2;
  }
  const std::vector<tiltmap_lcm::laser_scan_t> recorded = scans;
  // Every reading valid (no-return codes replaced by 4 m): the worst case, all 682 converted.
  for (auto& s : scans)
    for (auto& r : s.ranges_mm)
      if (r < 20) r = 4000;

  ScanConverter conv(MountGeometry{}, ConverterOptions{});
  PointBuffer out;
  double checksum = 0;
  auto run_on = [&](const std::vector<tiltmap_lcm::laser_scan_t>& scans, bool naive, double* us_per_scan,
                    double* beams_per_s) {
    // CPU time of this thread: on a loaded machine the wall clock would count other processes.
    auto cpu_s = tiltmap::thread_cpu_seconds;
    size_t nscans = 0, nbeams = 0;
    const double t0 = cpu_s();
    double elapsed = 0;
    while (elapsed < seconds) {
      for (auto& s : scans) {
        ScanData d;
        d.start_utime = s.scan_start_utime;
        d.timing = ScanTiming{s.scan_period_s, s.first_step, s.cluster};
        d.ranges_mm = s.ranges_mm.data();
        d.n = s.nranges;
        conv.convert(d, pan, tilt, poses, &out, naive);
        checksum += out.xyz.empty() ? 0 : out.xyz[0];
        ++nscans;
        nbeams += static_cast<size_t>(s.nranges);
      }
      elapsed = cpu_s() - t0;
    }
    *us_per_scan = elapsed * 1e6 / nscans;
    *beams_per_s = nbeams / elapsed;
  };
  auto run = [&](bool naive, double* us, double* bps) { run_on(scans, naive, us, bps); };
  double fast_us, fast_bps, naive_us, naive_bps, rec_us, rec_bps;
  run(false, &fast_us, &fast_bps);  // warm-up
  run(false, &fast_us, &fast_bps);
  if (std::getenv("SYNC_BENCH_FAST_ONLY")) {
    naive_us = naive_bps = 0;
  } else
    run(true, &naive_us, &naive_bps);
  run_on(recorded, false, &rec_us, &rec_bps);
  std::printf("sync.us_per_scan: %.2f us\n", fast_us);
  std::printf("sync.beams_per_s: %.0f beams/s\n", fast_bps);
  std::printf("sync.naive_us_per_scan: %.2f us\n", naive_us);
  std::printf("sync.naive_beams_per_s: %.0f beams/s\n", naive_bps);
  std::printf("sync.speedup_vs_naive: %.1f x\n", naive_us / fast_us);
  std::printf("sync.us_per_recorded_scan: %.2f us\n", rec_us);  // as recorded, no-returns dropped
  std::fprintf(stderr, "(%zu scans of %d readings from %s; checksum %.3f)\n", scans.size(), scans[0].nranges, argv[1],
               checksum);
  return 0;
}
