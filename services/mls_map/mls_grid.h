// The multi-level surface grid (docs/design.md §5): square cells over the floor, each holding its blocks
// in height order.  A plain library: no bus, no files; the server and the benchmark drive it.
//
// Layout for speed: cells live in fixed-size tiles (kTileSide² cells, allocated on first touch so
// memory follows the observed area and the map can grow past its initial extent), tiles in one
// contiguous array found through a dense directory over the touched tile range; blocks live in one
// pool, linked per cell by index (not pointer), recycled through a free list, so inserting a point
// allocates nothing in the steady state.
#pragma once
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

namespace tiltmap::mls {

constexpr int kTileBits = 5;
constexpr int kTileSide = 1 << kTileBits;          // 32 cells
constexpr int kTileCells = kTileSide * kTileSide;  // 1024 cells, 12 KiB
constexpr int32_t kNone = -1;

enum Kind : uint8_t { kHorizontal = 0, kVertical = 1 };

// One block: what the beams hit above a cell, as the map holds it (32 bytes).  Not the same type
// as planes::Block (services/planes/plane_detector.h), which is one row of a snapshot's block list:
// there z is the top of a vertical block (export_z() here) and its span is given as a height.
struct Block {
  float x, y, z;       // Kalman-filtered mean of the hits (m)
  float variance;      // of the mean height (m²): Kalman over the hits' z variances
  float bottom, top;   // span of the hits; bottom == top == z for a horizontal patch
  int32_t next;        // next block up in the same cell (kNone: the highest)
  uint32_t hits_kind;  // hit count << 1 | kind
  uint32_t hits() const { return hits_kind >> 1; }
  Kind kind() const { return static_cast<Kind>(hits_kind & 1u); }
  void set(uint32_t hits, Kind kind) { hits_kind = (hits << 1) | kind; }
  float height() const { return kind() == kVertical ? top - bottom : 0.0f; }
  // The z docs/design.md §8 exports: the top of a vertical block, the mean of a horizontal one.
  float export_z() const { return kind() == kVertical ? top : z; }
  // Vertical distance from z to the block (0 inside a vertical block's span).
  float distance(float zz) const {
    if (kind() == kHorizontal) return std::fabs(zz - this->z);
    return zz < bottom ? bottom - zz : zz > top ? zz - top : 0.0f;
  }
};
static_assert(sizeof(Block) == 32, "Block layout");

// A cell: the first (lowest) block, the observed band (mm): the lowest and highest z a beam
// passed through or ended in, and the band its blocks occupy (mm, rounded outwards, widened by
// the hole's half height: MlsGrid::band_pad_mm_), so that a beam passing above or below every
// block never touches the block pool.  12 bytes.
struct Cell {
  int32_t head = kNone;
  int16_t observed_lo_mm = INT16_MAX;  // > observed_hi_mm: never observed
  int16_t observed_hi_mm = INT16_MIN;
  int16_t blocks_lo_mm = INT16_MAX;  // > blocks_hi_mm: no block (padded: see above)
  int16_t blocks_hi_mm = INT16_MIN;
  bool observed() const { return observed_lo_mm <= observed_hi_mm; }
};

struct Options {
  double cell_size_m = 0.05;     // CELL_SIZE
  int32_t length_of_grid = 400;  // initial extent along x (cells)
  int32_t width_of_grid = 400;   // along y
  double origin_x_m = -8.0;      // world corner of cell (0, 0)
  double origin_y_m = -7.0;
  int32_t growth_cells = 2000;       // the map may grow this far beyond the initial extent (each side)
  double max_abs_z_m = 30.0;         // points and origins beyond |z| are rejected
  double max_range_m = 30.0;         // rays longer than this are rejected
  int64_t max_tiles = 4096;          // 48 MiB of cells (10 000 m² at 50 mm); beyond, new area is refused
  double min_sigma_z_m = 0.002;      // floor of a hit's height uncertainty (beam width, angle)
  double carve_margin_sigmas = 3.0;  // the carve stops max(m·cell, k·σ) short of the hit
  double carve_margin_cells = 0.5;
  // A vertical block sits where its hits are (its mean x, y), not all over its cell: a beam cuts
  // it only when it passes within this distance of that point (horizontally), so a beam grazing
  // a wall inside the wall's cells does not eat the wall.
  double vertical_carve_radius_cells = 0.25;
  uint32_t young_patch_hits = 3;       // patches with at most this many hits are cut like vertical blocks
  double traversable_step_m = 0.10;    // Triebel: a neighbour patch within this height
  int32_t traversable_neighbours = 5;  // ... in at least this many of the 8 neighbours
  // A point exactly on a cell boundary belongs to the cell on the sensor's side (the surface ends
  // the free space there); the hit is moved this far back along the beam to find its cell.
  double boundary_epsilon_m = 1e-4;
};

enum class Reject { kNone = 0, kNonFinite, kVariance, kBounds, kRange, kMemory };
const char* reject_name(Reject r);

struct Stats {
  int64_t points_in = 0, points_inserted = 0;
  int64_t rejected_nonfinite = 0, rejected_variance = 0, rejected_bounds = 0, rejected_range = 0;
  int64_t rejected_memory = 0;
  int64_t cells_traversed = 0;
  int64_t traversal_end_mismatch = 0;  // the stepping ended beside the hit's cell (rounding): 0
  int64_t blocks_created = 0, blocks_deleted = 0, blocks_cut = 0, blocks_split = 0;
  int64_t blocks_merged = 0, became_vertical = 0;
};

// A beam for the ray-consistency measure (OctoMap's: end cell occupied at the hit, every traversed
// cell free in the beam's height band).
struct Beam {
  float origin[3];
  float point[3];
  float variance;
};

// A beam's horizontal line and where its free part ends, for the distance of a block's position
// to it.  A vertical block (or a young patch) sits where its hits are: the beam passes through it
// only when that point is within `radius` of the line and short of the stop (the carve margin
// before the hit).  Without the second condition a noisy long reading (a hit 2σ behind a wall)
// cut holes in the wall block whose cell it entered before its stop, though the block itself
// lies beyond it: at 1 % range noise that ate walls; the office's noisy sweep had a ray
// consistency of 0.920, 0.978 with the stop.
struct RayLine {
  float ox, oy, ux, uy;  // origin, unit horizontal direction (0, 0 for a plumb beam)
  float stop;            // horizontal distance from the origin where the free part ends (m)
  // `stop_fraction`: the free part's share of the horizontal o->p distance.
  static RayLine of(const float o[3], const float p[3], double stop_fraction = 1.0) {
    const float dx = p[0] - o[0], dy = p[1] - o[1], n = std::sqrt(dx * dx + dy * dy);
    const float stop = static_cast<float>(stop_fraction) * n;
    return n > 1e-9f ? RayLine{o[0], o[1], dx / n, dy / n, stop} : RayLine{o[0], o[1], 0.0f, 0.0f, stop};
  }
  bool passes_near(float x, float y, float radius) const {
    const float rx = x - ox, ry = y - oy;
    if (ux == 0.0f && uy == 0.0f) return std::sqrt(rx * rx + ry * ry) <= radius;
    return std::fabs(rx * uy - ry * ux) <= radius && rx * ux + ry * uy <= stop;
  }
};

class MlsGrid {
 public:
  explicit MlsGrid(const Options& options = Options());

  const Options& options() const { return opt_; }
  const Stats& stats() const { return stats_; }
  void clear();

  // Inserts one beam: carve o→p, then add p (docs/design.md §5).  Bad input is counted and refused.
  Reject insert(const float origin[3], const float point[3], float variance);

  // Cell (i, j) of a world position (cells of the initial extent are 0..length-1).
  int64_t cell_i(double x) const { return static_cast<int64_t>(std::floor((x - opt_.origin_x_m) * inv_cell_)); }
  int64_t cell_j(double y) const { return static_cast<int64_t>(std::floor((y - opt_.origin_y_m) * inv_cell_)); }
  bool in_bounds(int64_t i, int64_t j) const {
    return i >= min_cell_i_ && i < max_cell_i_ && j >= min_cell_j_ && j < max_cell_j_;
  }

  // Read access.  nullptr where nothing was ever touched.
  const Cell* cell(int64_t i, int64_t j) const;
  const Block& block(int32_t index) const { return blocks_[static_cast<size_t>(index)]; }
  // Range of touched cells (inclusive); false when the map is empty.
  bool touched_range(int64_t& i0, int64_t& j0, int64_t& i1, int64_t& j1) const;
  size_t block_count() const { return live_blocks_; }
  size_t memory_bytes() const;
  // Triebel et al.: at least `traversable_neighbours` of the 8 neighbours hold a horizontal patch
  // within traversable_step_m of this horizontal block.
  bool traversable(int64_t i, int64_t j, const Block& b) const;

  // Restoring a map (checkpoint, MLS_LOAD, merge): blocks are given lowest first per cell.
  void append_block(int64_t i, int64_t j, const Block& b);
  void set_observed_mm(int64_t i, int64_t j, int16_t lo_mm, int16_t hi_mm);
  // Map merge: every block of `other` joins this map by the point rules (fused with a block within
  // a cell size, else inserted in order); observed bands are united.
  void merge(const MlsGrid& other);

  // The ray-consistency measure of one beam against the current map.
  enum class RayCheck : int {
    kConsistent = 0,         // a block at the hit in the end cell, nothing in the beam's way
    kEndMissing = 1,         // no block at the hit in the end cell
    kTraversedOccupied = 2,  // a cell the beam crossed is occupied in the beam's band
    kDegenerate = 3,         // a beam of no length, or not finite
  };
  bool ray_consistent(const Beam& beam) const { return ray_check(beam) == RayCheck::kConsistent; }
  RayCheck ray_check(const Beam& beam) const;

  static int16_t to_mm_lo(double z);
  static int16_t to_mm_hi(double z);

 private:
  Options opt_;
  double inv_cell_;
  // The hole's half height (cell/8), rounded up, + 2 mm for the floors to mm in walk: the cells'
  // block bands carry it, so the walk's band test is two compares.
  int32_t band_pad_mm_;
  int64_t min_cell_i_, max_cell_i_, min_cell_j_, max_cell_j_;
  Stats stats_;
  // Tiles: cells_[tile * kTileCells + local]; dir_ maps a tile coordinate to its tile or kNone.
  std::vector<Cell> cells_;
  std::vector<int32_t> dir_;
  int64_t dir_ti0_ = 0, dir_tj0_ = 0, dir_ni_ = 0, dir_nj_ = 0;
  std::vector<Block> blocks_;
  int32_t free_head_ = kNone;
  size_t live_blocks_ = 0;

  Cell& touch(int64_t i, int64_t j);
  Cell* tile_cells(int64_t ti, int64_t tj);  // allocates the tile on first touch
  static size_t local_index(int64_t i, int64_t j) {
    return static_cast<size_t>((i & (kTileSide - 1)) | ((j & (kTileSide - 1)) << kTileBits));
  }
  int32_t tile_of(int64_t ti, int64_t tj) const;
  void grow_directory(int64_t ti, int64_t tj);
  int32_t new_block();
  void free_block(int32_t index);
  void carve_cell(Cell& c, float zl, float zh, bool end_cell, float pz, const RayLine& ray);
  // The insertion's traversal (insert, walk): where the ray is (its tile, offsets into cells_,
  // the t it leaves the tile at) and what stays fixed along it.
  struct TilePlace {
    std::ptrdiff_t at, base;
    int64_t ti, tj, t_leave_fx;
  };
  struct RaySpan {  // what a cell's carve needs
    float oz, seg_dz, pz;
    double t_stop;
    RayLine line;
  };
  struct RayWalk {
    int64_t n, di_fx, dj_fx;
    int64_t z0_q;  // the origin's height in mm/1024, times 2^32 (the scale of t * dz_q)
    int64_t dz_q, pz_fx, t_stop_fx;
    int step_i, step_j;
    RaySpan span;
  };
  TilePlace enter_tile(int64_t i, int64_t j, int step_i, int step_j, int64_t ni_fx, int64_t nj_fx, int64_t di_fx,
                       int64_t dj_fx);
  template <bool kRising>
  TilePlace walk(const RayWalk& w, int64_t ni_fx, int64_t nj_fx, TilePlace tile);
  void carve_span(Cell& c, int64_t t_enter_fx, int64_t t_exit_fx, bool end_cell, const RaySpan& r);
  float vertical_radius_ = 0.0125f;
  void add_point(Cell& c, float px, float py, float pz, float variance);
  void fuse_block(Cell& c, const Block& incoming);
  void refresh_band(Cell& c) const;
  void widen_band(Cell& c, const Block& b) const;
  int16_t padded_lo(int16_t mm) const;  // a band end in mm, widened by band_pad_mm_
  int16_t padded_hi(int16_t mm) const;
  static void kalman(Block& b, float px, float py, float pz, float variance);
  float carve_margin(float variance) const;
  static RayLine free_line(const float o[3], const float p[3], double t_stop, double back);
};

}  // namespace tiltmap::mls
