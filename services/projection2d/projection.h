// The 2D navigation grid sized to the robot (docs/design.md §6): every cell of an MLS map classified as
// free, obstacle, negative obstacle (a drop) or unknown.  A plain library: no LCM, no MRPT.
//
//   ProjectionParams p;  p.robot_size_m = 0.5;
//   NavGrid g = project(blocks, p);          // blocks: an mls_block_list_t
//
// Rule per cell (floor = the robot's support, z0 = the nominal floor):
//  1. support s = the highest horizontal patch (or a vertical block no taller than a step) whose top
//     is at or below z0 + step_height; band reference r = s when s >= z0 - step_height, else z0.
//  2. OBSTACLE when any block reaches into the band (r + step_height, r + robot_size): a leg, a
//     wall, a table top lower than the robot.
//  3. NEGATIVE_OBSTACLE when s < z0 - step_height (pit bottom, stair treads), when there is no
//     support but a beam passed below z0 - step_height (a hole: the floor is missing where the beams
//     went), when a beam passed more than step_height below s in the cell (the support covers only
//     part of it: a pit's rim), or when a 4-neighbour's support is more than step_height above s
//     (a drop edge).
//  4. FREE when s exists (and is traversable, if the map's TRAVERSABLE flags are used), or when
//     there is no support but the beams came down to the floor band (observed_z_min <= z0 +
//     step_height) without a hit: a grazing floor between two scan lines (see 6).
//  5. UNKNOWN otherwise: never observed, or observed only above the band's bottom.
//  6. Gaps between scan lines: a grazing cell is free only between floor supports on both sides
//     (within scan_gap cells), and a free cell between obstacles on both sides (within obstacle_gap
//     cells) is an obstacle (a table top seen as lines).
#pragma once
#include <array>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

#include <tiltmap_lcm/mls_block_list_t.hpp>

namespace tiltmap::projection2d {

enum CellClass : int8_t { kUnknown = 0, kFree = 1, kObstacle = 2, kNegative = 3 };

// How the MLS map's TRAVERSABLE block flag (Triebel's rule, docs/design.md §5) is used.
enum class TraversableRule : int {
  kIgnore = 0,   // every floor patch can support the robot
  kRequire = 1,  // a floor patch without the flag is an obstacle (rough ground)
  kAuto = 2,     // kRequire when any block of the map carries the flag, else kIgnore
};

struct ProjectionParams {
  double robot_size_m = 0.5;    // robot height: the top of the band that must be clear (robot_size)
  double step_height_m = 0.10;  // highest step the robot climbs; the band starts here (step_height)
  double floor_z_m = 0.0;       // nominal floor height of the world frame (floor_z)
  TraversableRule traversable = TraversableRule::kIgnore;
  int scan_gap_cells = 8;       // floor lines up to this many cells away on both sides bridge a grazing cell (scan_gap)
  int obstacle_gap_cells = 4;   // obstacles up to this many cells away on both sides close a free cell (obstacle_gap)
};

struct NavGrid {
  double resolution_m = 0.05;
  double x_min_m = 0, y_min_m = 0;  // world corner of cell (0, 0)
  int width = 0, height = 0;        // cells along x, along y
  std::vector<int8_t> classes;      // row-major from (x_min, y_min): k = iy * width + ix
  std::vector<float> floor_z;       // support height per cell, NaN where none
  std::array<int32_t, 4> counts{};  // cells per class
  int64_t rejected_blocks = 0;      // blocks outside the region or with non-finite numbers
};

// Thrown for a map that cannot be projected at all (no region, a region too large).
struct ProjectionError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

constexpr int64_t kMaxCells = 16 * 1024 * 1024;  // a hostile region cannot make us allocate more

// Projects the MLS map onto its region's 2D grid.  Bad blocks are skipped and counted.
NavGrid project(const tiltmap_lcm::mls_block_list_t& map, const ProjectionParams& params);
// The same into `out`, reusing its buffers (no allocation when the size is unchanged).
void project_into(const tiltmap_lcm::mls_block_list_t& map, const ProjectionParams& params, NavGrid& out);

const char* class_name(int8_t c);

}  // namespace tiltmap::projection2d
