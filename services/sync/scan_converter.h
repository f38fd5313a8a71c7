// One laser scan to world points (docs/design.md §4): for every reading its time, the pan and tilt at
// that time from the moves in force, the robot pose at that time, and the DH chain.
//
// sync.algorithm chooses how the PTU's position is taken (so the three can be compared on the
// same data):
//   1 stop-and-go: one pan/tilt/pose for the scan, and the scan is refused if an axis moved;
//   2 one tilt per revolution (the thesis' algorithm 2): pan/tilt/pose at the scan's start;
//   3 per beam (default): pan, tilt and pose at each reading's own time.
#pragma once
#include <array>
#include <cmath>
#include <cstdint>
#include <vector>

#include "axis_history.h"
#include "calibration.h"
#include "kinematics.h"
#include "pose_history.h"
#include "scan_timing.h"

namespace tiltmap::sync {

enum class Algorithm { kStopAndGo = 1, kPerRevolution = 2, kPerBeam = 3 };

struct ConverterOptions {
  Algorithm algorithm = Algorithm::kPerBeam;
  double min_range_m = 0.020;         // below: the URG's error codes
  double max_range_m = 5.600;         // beyond: dropped (the URG's DMAX)
  double origin_tolerance_m = 0.001;  // a new origin once the sensor moved this much in a scan
  Calibration calibration;            // the rig's deviations (calibration.h); identity: the drawing's
};

struct ScanData {
  int64_t start_utime = 0;  // host time of step 0
  ScanTiming timing;
  const int32_t* ranges_mm = nullptr;
  int n = 0;
};

enum class ConvertStatus { kOk, kMoving, kUnknownAxes };

struct PointBuffer {
  std::vector<float> xyz, variance, dt, origins;  // xyz and origins: 3 per entry
  std::vector<int32_t> origin_index;
  std::array<int64_t, 20> dropped_code{};  // readings dropped per URG error code
  int64_t dropped_invalid = 0;             // negative values (not a URG code)
  int64_t dropped_far = 0;                 // beyond max_range
  size_t size() const { return variance.size(); }
  size_t norigins() const { return origins.size() / 3; }
  void clear();
  void reset_counters();
};

// σ(m) = max(10 mm, 1 % of m) (docs/design.md §3), as a variance in m².
inline double range_variance(double r_m) {
  const double s = r_m * 0.01 > 0.010 ? r_m * 0.01 : 0.010;
  return s * s;
}

class ScanConverter {
 public:
  ScanConverter(const MountGeometry& mount, const ConverterOptions& options);

  const MountGeometry& mount() const { return mount_; }
  const ConverterOptions& options() const { return opt_; }

  // Appends the scan's points to `out` (cleared first).  `naive`: the same with three 4×4
  // products and library trigonometry per beam (reference for tests and the benchmark; it applies
  // a calibration's clock offset and encoder zeros but not its laser offset and angles).
  ConvertStatus convert(const ScanData& scan, const AxisHistory& pan, const AxisHistory& tilt, const PoseHistory& poses,
                        PointBuffer* out, bool naive = false);

 private:
  MountGeometry mount_;
  ConverterOptions opt_;
  // cos/sin of L and the centre step per reading, for the last (first_step, cluster, n) seen.
  int tab_first_ = -1, tab_cluster_ = -1, tab_n_ = -1;
  std::vector<double> cosL_, sinL_, step_;
  void ensure_table(const ScanTiming& t, int n);
  // Scratch of the vectorised whole-scan path (pan and robot still, tilt one quadratic).
  std::vector<float> kx_, ky_, kz_, kdtf_, cosLf_, sinLf_;
  bool convert_general_ = false;
  double tol_angle_ = 0;
  double kdt_period_ = -1;
  // tilt == nullptr: the tilt is V_fixed for the whole scan (algorithms 1 and 2).
  void fast_scan(const ScanData& scan, const AxisHistory* tilt, double V_fixed, double cP, double sP, double rx,
                 double ry, double min_mm, double max_mm, PointBuffer* out);
};

}  // namespace tiltmap::sync
