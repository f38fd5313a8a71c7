// The 2D navigation grid sized to the robot (docs/design.md §6.2): every cell of an MLS map classified as
// free, obstacle, negative obstacle (a drop) or unknown.  A plain library: no LCM, no MRPT.
//
//   ProjectionParams p;  p.robot_size_m = 0.5;  p.has_pose = true;  p.robot_x_m = 2;  p.robot_y_m = 3;
//   NavGrid g = project(blocks, p);          // blocks: an mls_block_list_t
//
// The ground is what the robot can reach (ground = kReachable, the default).  A cell's levels are
// the tops of its blocks (a block taller than a step only where a surface patch beside it continues
// it: a platform's edge; not where the beams stopped seeing a wall's face); a level is a place to
// stand when nothing reaches into its band (level + step_height, level + robot_size), its slope is
// at most max_slope and it carries the TRAVERSABLE flag when the rule asks for it.  The map's range
// noise is not taken for surfaces: a block of a hit or two at a height a wall's face covers is no
// block at all beside the face (a wall: a vertical block of 5 hits or more taller than a step), or
// farther out, within 3 sigma of the range noise at its distance from the sensor (at most 3 cells),
// or in front of a face seen as scattered hits (3 patches or more above a step, 5 hits in all),
// unless two of the cells around it have a hit at its height (a shelf's board, a table top's line);
// a patch of a hit or two that the cell's beams passed under is no level.
//  1. Seed.  The robot's cell must be in the region (else OFF_MAP).  Outward from it, in each of 16
//     directions the nearest surface patches below the sensor (whose height the beams' highest
//     point over the robot gives) vote; the levels within one step of each other that the most
//     directions saw give the robot's ground z_r, and those of them a straight line from the robot
//     reaches without crossing an obstacle at z_r are the seeds (none, or an obstacle in the
//     robot's own cell: NO_GROUND, a pose inside a wall).  The robot's footprint
//     (footprint_radius), which the sensor never sees, is ground at z_r.  Without a pose, every
//     level within a step of floor_z seeds (status NO_POSE).
//  2. Growth, breadth first.  From a place to stand at level z the ground spreads to a
//     4-neighbour's level within z ± step_height (a patch of a hit or two only within 3 cm; a step
//     down only onto a patch no beam passed under: below an edge one sees a wall's face; a patch
//     with blocks stacked on it less than a step apart only when the stack's top is within a step
//     too: a riser hit by several scan lines is a face, not a stair); else
//     through the neighbour at z when its beams came down to within a step of z without a hit,
//     unless they went more than 1 cm below z (then it may be over an edge: the carried ground
//     stops there, a neighbour's own level within a step is still reached from it); else across it when nothing of it
//     was seen at or below z + step and nothing of it reaches into the band (8 cells never seen, 40 seen only above:
//     the shadow of something tall).  A level reached with something in its band is an obstacle, one with a beam more
//     than a step below it in the cell is a rim (a drop); neither spreads the ground.  A cell reached at several levels
//     (a bridge, a mezzanine over a floor) keeps the place to stand nearest z_r.
//  3. Slope.  On the grown ground, a cell's slope is the smaller of its forward and backward rises
//     along x and along y, each the median of the rises between the next 3 cells (a step's flat
//     side, a stair's tread give 0; a ramp its slope).  Cells steeper than max_slope with another
//     such cell beside them are obstacles, and what the ground reached only through them is grown
//     again without them; so is a cell on the top of a piece of a face between a lower and a
//     higher neighbour more than a step apart (one riser the map split in two).
//  4. Ground cells are FREE, or NEGATIVE at a drop edge: a 4-neighbour with nothing within
//     z ± step_height (or only a hit or two, the edge's noise spilt over it) and a block or beam
//     more than a step below z, or, walking away from the cell
//     (up to scan_gap cells), a shadow whose beams sink steadily below z and reach more than a step
//     below it (the far side of an edge the sensor looked over).  A cell the ground was carried
//     through is free when its beams came down to within 2 cm of the ground (they ended there) or
//     come down on it, or on a face standing on it, farther from the sensor (within scan_gap cells,
//     or where a straight beam from the sensor over the cell's lowest point comes down, at most 3
//     scan_gaps) without sinking more than a step below it on the way; else free between floor
//     patches (6), else unknown.  One whose beams went more than 3 cm below the ground is free
//     between floor patches, else NEGATIVE, unless a 4-neighbour stands less than a step lower and
//     its beams stayed above that ground (the shadow of a step low enough to climb): then it is
//     ground at that neighbour's level, as above.
//  5. Cells not reached: the band is measured from the nearest place to stand's ground r:
//     OBSTACLE when a block reaches into (r + step_height, r + robot_size) (a wall, a box, a table
//     top lower than the robot, a platform without a ramp); NEGATIVE when the highest level at or
//     below r + step_height is lower than r − step_height, or beams went more than a step below it
//     in the cell, or there is none and a beam went below r − step_height (a pit, stairs down, a
//     level only reachable by a step too high); else a place to stand nothing reached, or a cell
//     without a hit whose beams ended in the band (a table top's hits put in the next cells by the
//     range noise), or anything else: unknown unless (6) closes it.
//  6. Gaps between scan lines: a grazing cell is free between floor patches on both sides (within
//     scan_gap cells, along a row or a column); a free cell or a cell not reached (seen or not)
//     between overhangs on both sides (within obstacle_gap cells: obstacles made of surface
//     patches above the band's bottom, a table top seen as lines; not walls or legs) is an
//     obstacle: a robot cannot pass there, whatever the hole in the lines holds.
//
// ground = kNominalFloor is the single-level rule the reachability replaced (kept for comparison
// and the benchmark's baseline): support s = the highest patch at or below floor_z + step_height;
// the band from r = s (s >= floor_z - step_height) else floor_z; negative below floor_z - step_height,
// at a hole, a rim, or below a 4-neighbour's support by more than a step.
#pragma once
#include <array>
#include <cstdint>
#include <limits>
#include <stdexcept>
#include <string>
#include <tiltmap_lcm/mls_block_list_t.hpp>
#include <vector>

namespace tiltmap::projection2d {

enum CellClass : int8_t { kUnknown = 0, kFree = 1, kObstacle = 2, kNegative = 3 };

// How the MLS map's TRAVERSABLE block flag (Triebel's rule, docs/design.md §5) is used.
enum class TraversableRule : int {
  kIgnore = 0,   // every floor patch can support the robot
  kRequire = 1,  // a floor patch without the flag is an obstacle (rough ground)
  kAuto = 2,     // kRequire when any block of the map carries the flag, else kIgnore
};

// Where the ground comes from.
enum class GroundRule : int {
  kNominalFloor = 0,  // levels within step_height of floor_z (the old single-level rule)
  kReachable = 1,     // levels the robot reaches from where it stands (the rule above)
};

// nav_grid_t.STATUS_*: whether the grid can be used.
enum class GridStatus : int8_t {
  kOk = 0,        // ground grown from the robot's pose
  kNoPose = 1,    // no pose: ground grown from every level within a step of floor_z
  kNoGround = 2,  // error: nothing to stand on at the pose; the grid is all unknown
  kOffMap = 3,    // error: the pose is outside the map's region; the grid is all unknown
};
const char* status_name(GridStatus s);
inline bool status_usable(GridStatus s) { return s == GridStatus::kOk || s == GridStatus::kNoPose; }

struct ProjectionParams {
  double robot_size_m = 0.5;    // robot height: the top of the band that must be clear (robot_size)
  double step_height_m = 0.10;  // highest step the robot climbs; the band starts here (step_height)
  double floor_z_m = 0.0;       // nominal floor height (floor_z): the seeds without a pose, kNominalFloor's floor
  TraversableRule traversable = TraversableRule::kIgnore;
  int scan_gap_cells = 8;      // floor lines up to this many cells away on both sides bridge a grazing cell (scan_gap)
  int obstacle_gap_cells = 4;  // obstacles up to this many cells away on both sides close a free cell (obstacle_gap)
  GroundRule ground = GroundRule::kReachable;
  double max_slope_deg = 15.0;  // steepest surface the robot drives on (max_slope)
  bool has_pose = false;        // the robot's position is known (ROBOT_POSE or robot_pos_x/y)
  double robot_x_m = 0, robot_y_m = 0;
  double footprint_radius_m = 0.20;  // the robot's own footprint: ground even though never seen
  double seed_radius_m = 3.0;        // how far from the robot its ground is looked for
};

struct NavGrid {
  double resolution_m = 0.05;
  double x_min_m = 0, y_min_m = 0;  // world corner of cell (0, 0)
  int width = 0, height = 0;        // cells along x, along y
  std::vector<int8_t> classes;      // row-major from (x_min, y_min): k = iy * width + ix
  std::vector<float> floor_z;       // the cell's ground (reached level), else its support; NaN where none
  std::array<int32_t, 4> counts{};  // cells per class
  int64_t rejected_blocks = 0;      // blocks outside the region or with non-finite numbers
  GridStatus status = GridStatus::kOk;
  std::string status_detail;                                       // why, when the status is not kOk
  float robot_ground_z = std::numeric_limits<float>::quiet_NaN();  // z_r (NaN: none)
  int steep_cells = 0;                                             // cells refused as steeper than max_slope

  // Work buffers of the reachable rule, kept between calls so that projecting the next snapshot
  // into the same NavGrid allocates nothing when the sizes do not grow.
  struct Scratch {
    std::vector<int32_t> block_cell, cell_start, cell_fill;
    struct Block {
      float top, bottom;
      uint16_t hits;     // the map's hit count (at most 65535)
      uint8_t vertical;  // the map's kind
      uint8_t level;     // its top is a level (not a hit or two the beams passed under)
      uint8_t support;   // a level one may stand on (the TRAVERSABLE rule permitting)
      uint8_t stand;     // ... and nothing of its cell reaches into its band
      uint8_t visited;   // reached by the growth
    };
    std::vector<Block> blocks;  // per bbox cell, consecutive (CSR by cell_start)
    struct Node {
      int32_t cell;    // bbox index
      int32_t block;   // index into blocks, -1 when the ground is carried through the cell
      int32_t parent;  // queue index of the node that reached it, -1 for a seed
      float z;
    };
    std::vector<Node> seeds, queue, old_queue, frontier;
    std::vector<float> zmin, ground, ref, levels;
    std::vector<uint8_t> state, seen_grazing, crossed, steep, reset, tainted;
    std::vector<uint64_t> row_bits[6], row_work[6];  // the scan-gap rule on rows of bits
    std::vector<float> seed_levels, seed_sorted;
    std::vector<int32_t> seed_cells, seed_blocks;
    struct Wall {
      int32_t cell;
      float lo, hi;
    };
    std::vector<Wall> walls;  // the wall blocks' spans, for the spill rule
    // The part of the last grid written (classes, floor_z), for clearing only that next time.
    int dirty_width = -1, dirty_height = -1, dirty_x_lo = 0, dirty_x_hi = -1, dirty_y_lo = 0, dirty_y_hi = -1;
  } scratch;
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
