// Plane extraction on MLS blocks: the thesis' variant of Efficient RANSAC (docs/design.md §6; Schnabel,
// Wahl & Klein 2007, on blocks instead of points).  A plain library: no LCM, no I/O.
//
//   PlaneOptions opt;                       // filled from planes.toml by the process
//   PlaneResult r = detect_planes(blocks, opt);
#pragma once
#include <Eigen/Core>
#include <cmath>
#include <cstdint>
#include <string>
#include <vector>

namespace tiltmap::planes {

// One MLS block as the snapshot gives it (mls_block_list_t columns, metres).  Not mls::Block (the
// map server's own record, services/mls_map/mls_grid.h, which keeps a vertical block's mean z and
// its bottom and top): here z is what the block list carries, the top of a vertical block.
struct Block {
  int32_t i = 0, j = 0;       // cell
  float x = 0, y = 0, z = 0;  // mean x, y; z = mean (horizontal) or top (vertical)
  float height = 0;           // 0 horizontal; > 0 vertical, spanning [z - height, z]
  bool vertical = false;
  // The point a block stands for in distances and fits: its mean, or the middle of its span.
  Eigen::Vector3d centre() const { return {x, y, z - 0.5 * height}; }
};

enum class Label : int8_t { kOther = 0, kFloor = 1, kCeiling = 2, kWall = 3, kTable = 4, kRamp = 5 };
const char* label_name(Label label);

// docs/design.md §7 parameters in SI units (the TOML holds degrees and mm; the process converts).
struct PlaneOptions {
  double max_angle_rad = 15.0 * 3.14159265358979323846 / 180.0;  // max_angle (deg)
  double epsilon_m = 0.030;                                      // epsilon (mm)
  double probability = 0.99;                                     // probability
  int radius_cells = 3;                                          // radius (cells)
  double cell_size_m = 0.05;                                     // cell_size (mm)
  int min_inliers = 50;                                          // τ: the smallest plane worth extracting (blocks)
  int batch = 8;                    // candidates drawn between acceptance tests (the thesis' t)
  int64_t max_candidates = 50000;   // safety cap on candidates per snapshot
  bool similar_normal_test = true;  // false: the original test against every remaining block
  bool split_components = false;    // keep only the largest connected piece of each plane
  double merge_distance_m = 0.10;   // parallel planes this close whose blocks lie side by side merge
  // Where the sensor was (world, m; NaN = unknown).  No surface passes through the sensor, but
  // the hits of one scan line do (a fan): a plane within fan_distance of it is refused.
  double sensor_x_m = NAN, sensor_y_m = NAN;
  double fan_distance_m = 0.16;  // from the tilt axis: a scan plane passes 0.1 m from it (docs/design.md §4)
  uint64_t seed = 1;
  // Labels: the sensor height (robot_laser_height), how close to z = 0 the floor must be, how far
  // from horizontal / vertical a plane may be to count as such, the smallest ceiling.
  double sensor_height_m = 1.0;
  double floor_max_abs_z_m = 0.25;
  double label_angle_rad = 10.0 * 3.14159265358979323846 / 180.0;  // walls: within it of vertical
  double ceiling_min_area_m2 = 1.0;
  // A plane sloped at least ramp_min_slope is no longer horizontal; up to ramp_max_slope, seen from
  // above and starting at the floor (or at another ramp's top), it is a ramp.
  double ramp_min_slope_rad = 3.0 * 3.14159265358979323846 / 180.0;
  double ramp_max_slope_rad = 20.0 * 3.14159265358979323846 / 180.0;
};

struct Plane {
  int id = 0;
  Eigen::Vector3d point = Eigen::Vector3d::Zero();    // inliers' barycentre
  Eigen::Vector3d normal = Eigen::Vector3d::UnitZ();  // unit, oriented toward the sensor
  std::vector<int> inliers;                           // indices into the block list
  double rms_m = 0;
  Label label = Label::kOther;
  // Extent: the inliers' bounding rectangle in the plane along axis_u, axis_v from point.
  Eigen::Vector3d axis_u = Eigen::Vector3d::UnitX(), axis_v = Eigen::Vector3d::UnitY();
  double min_u = 0, max_u = 0, min_v = 0, max_v = 0;
  bool vertical_blocks = false;  // made of vertical blocks (else horizontal patches)
};

struct PlaneResult {
  std::vector<Plane> planes;
  std::vector<int> leftover;             // blocks in no plane
  std::vector<Eigen::Vector3d> normals;  // per block (unit; zero when it had too few neighbours)
  int64_t candidates = 0;                // candidates generated
  int64_t draws = 0;                     // random first blocks drawn (some give no candidate)
  int64_t fans_refused = 0;              // accepted candidates refused as a scan line's fan
  int64_t fan_candidates = 0;            // candidates refused as soon as drawn (through the sensor)
  double normals_ms = 0, ransac_ms = 0;  // informative only (never part of the output messages)
};

// Normals per block by PCA over the same-kind blocks within radius cells (docs/design.md §6).  Vertical
// blocks contribute their bottom, middle and top points.  Near an edge the flattest of the full
// neighbourhood and its four half-neighbourhoods wins, so a corner's blocks keep their wall's
// normal instead of the average of two walls.
std::vector<Eigen::Vector3d> block_normals(const std::vector<Block>& blocks, const PlaneOptions& opt);

// The whole extraction: normals, candidates, acceptance, refit, labels.  Deterministic for a
// given seed and block order.
PlaneResult detect_planes(const std::vector<Block>& blocks, const PlaneOptions& opt);

// Same, with normals given (e.g. to compare methods on one set of normals).
PlaneResult detect_planes_with_normals(const std::vector<Block>& blocks, const std::vector<Eigen::Vector3d>& normals,
                                       const PlaneOptions& opt);

// Labels every plane (floor, ceiling, wall, table, other) from its attitude and height.
void label_planes(std::vector<Plane>& planes, const PlaneOptions& opt);

// Candidates needed to find a plane of n blocks among N with probability p, k = 3 blocks per
// candidate: T = ln(1 - p) / ln(1 - (n/N)^3) (thesis §4.4.2).
double candidates_needed(double n, double N, double p);

}  // namespace tiltmap::planes
