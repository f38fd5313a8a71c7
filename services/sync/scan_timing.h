// When each reading of a URG-04LX scan was measured (docs/design.md §4, the thesis' algorithm 3):
// reading i of a scan starting (step 0) at t_s covers steps first_step + i·cluster ... ; its
// time is that of its centre step, t_i = t_s + (first_step + i·cluster + (cluster−1)/2)/(1024 f).
// For a full scan (first_step 44, cluster 1) that is t_s + (44 + i)/(1024 f).
#pragma once

namespace tiltmap::sync {

struct ScanTiming {
  double period_s = 0.1;  // 1/f
  int first_step = 44;
  int cluster = 1;

  static constexpr int kStepsPerRevolution = 1024;

  double centre_step(int i) const { return first_step + i * cluster + 0.5 * (cluster - 1); }
  // Seconds after the scan's start (step 0).
  double dt(int i) const { return centre_step(i) * period_s / kStepsPerRevolution; }
};

}  // namespace tiltmap::sync
