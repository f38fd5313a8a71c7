#include "projection.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <limits>
#include <optional>

namespace tiltmap::projection2d {
namespace {

using L = tiltmap_lcm::mls_block_list_t;
constexpr float kNaN = std::numeric_limits<float>::quiet_NaN();

bool map_has_traversable_flags(const L& m) {
  for (int8_t f : m.flags)
    if (f & L::TRAVERSABLE) return true;
  return false;
}

constexpr CellClass kUntraversableMark =
    static_cast<CellClass>(4);                                 // a support without the TRAVERSABLE flag (pass 1 -> 3)
constexpr CellClass kGrazingMark = static_cast<CellClass>(5);  // no support, beams down to the floor band (pass 3 -> 4)
constexpr CellClass kSinkMark = static_cast<CellClass>(6);    // ground carried through, beams below it (reachable rule)
constexpr CellClass kIslandMark = static_cast<CellClass>(7);  // a place to stand nothing reached (reachable rule)

// The gaps between scan lines.  Far from the sensor the lines of one sweep lie several cells
// apart on the floor and on a table top.  A grazing cell (beams down to the ground, no hit) is free
// only between floor patches at most scan_gap cells away on both sides along a row or a column
// (else it is unknown: the shadow behind a drop edge looks the same); a free cell between
// obstacles at most obstacle_gap cells away on both sides is an obstacle (a table top seen as
// lines; a robot cannot pass a gap of 2 * obstacle_gap - 1 cells anyway).  `is_floor(x, y, k)`
// says whether cell (x, y), index k, is such a floor patch, `closes(x, y, k)` whether an
// obstacle there closes such a gap.
template <class IsFloor, class Closes>
void close_scan_gaps(NavGrid& g, const ProjectionParams& p, IsFloor is_floor, Closes closes, int x_lo, int x_hi,
                     int y_lo, int y_hi) {
  const int W = g.width, G = std::max(0, p.scan_gap_cells), GO = std::max(0, p.obstacle_gap_cells);
  const int nx = x_hi - x_lo + 1, ny = y_hi - y_lo + 1;
  const size_t n = static_cast<size_t>(nx) * ny;
  int8_t* cls = g.classes.data();
  // Per bbox cell: bit0 floor patch, bit1 obstacle (before any change); distances in rows to the
  // nearest such cell below (capped).
  std::vector<uint8_t> bits(n), below_f(n), below_o(n);
  constexpr int kFar = 1 << 20;
  std::vector<int> last_f(nx, -kFar), last_o(nx, -kFar);
  for (int y = y_lo; y <= y_hi; ++y) {
    for (int x = x_lo; x <= x_hi; ++x) {
      const int64_t k = static_cast<int64_t>(y) * W + x;
      const size_t b = static_cast<size_t>(y - y_lo) * nx + (x - x_lo);
      const bool f = is_floor(x, y, k), o = cls[k] == kObstacle && closes(x, y, k);
      bits[b] = static_cast<uint8_t>(f | (o << 1));
      below_f[b] = static_cast<uint8_t>(std::min(255, y - last_f[x - x_lo]));
      below_o[b] = static_cast<uint8_t>(std::min(255, y - last_o[x - x_lo]));
      if (f) last_f[x - x_lo] = y;
      if (o) last_o[x - x_lo] = y;
    }
  }
  std::vector<int> next_f(nx, kFar), next_o(nx, kFar), left_f(nx), left_o(nx), right_f(nx), right_o(nx);
  for (int y = y_hi; y >= y_lo; --y) {
    const uint8_t* rb = bits.data() + static_cast<size_t>(y - y_lo) * nx;
    int lf = -kFar, lo = -kFar;
    for (int i = 0; i < nx; ++i) {
      left_f[i] = i - lf;
      left_o[i] = i - lo;
      if (rb[i] & 1) lf = i;
      if (rb[i] & 2) lo = i;
    }
    int rf = kFar, ro = kFar;
    for (int i = nx - 1; i >= 0; --i) {
      right_f[i] = rf - i;
      right_o[i] = ro - i;
      if (rb[i] & 1) rf = i;
      if (rb[i] & 2) ro = i;
    }
    int8_t* out = cls + static_cast<int64_t>(y) * W + x_lo;
    const size_t row0 = static_cast<size_t>(y - y_lo) * nx;
    for (int i = 0; i < nx; ++i) {
      int8_t c = out[i];
      if (c == kGrazingMark || c == kSinkMark) {
        const bool across = left_f[i] <= G && right_f[i] <= G;
        const bool along = below_f[row0 + i] <= G && next_f[i] - y <= G;
        c = (across || along) ? kFree : (c == kSinkMark ? kNegative : kUnknown);
      }
      if ((c == kFree || c == kIslandMark) && GO > 0) {
        const bool across = left_o[i] <= GO && right_o[i] <= GO;
        const bool along = below_o[row0 + i] <= GO && next_o[i] - y <= GO;
        if (across || along) c = kObstacle;
      }
      if (c == kIslandMark) c = kUnknown;
      out[i] = c;
    }
    for (int i = 0; i < nx; ++i) {
      if (rb[i] & 1) next_f[i] = y;
      if (rb[i] & 2) next_o[i] = y;
    }
  }
}

// The same rule as close_scan_gaps, on rows of bits: one bit per cell of the box for each of
// floor, grazing, free, obstacle, sink and island (words of 64 along x, a row of zero words either side and
// max(G, GO) zero rows above and below), so that "a floor within G cells to the left and one
// to the right" is an OR of shifted words.
class RowBits {
 public:
  enum Kind { kFloor = 0, kGrazing = 1, kFreeBit = 2, kObstacleBit = 3, kSink = 4, kIsland = 5 };
  RowBits(std::vector<uint64_t> (&bits)[6], std::vector<uint64_t> (&work)[6], int nx, int ny, int pad_rows)
      : bits_(bits), work_(work), ny_(ny), pad_(pad_rows), words_((nx + 63) / 64 + 2) {
    const size_t n = static_cast<size_t>(words_) * (ny + 2 * pad_rows);
    for (auto& v : bits_) v.assign(n, 0);
    for (auto& v : work_) v.assign(words_, 0);
  }
  void set(Kind k, int x, int y) {
    bits_[k][static_cast<size_t>(y + pad_) * words_ + 1 + (x >> 6)] |= uint64_t{1} << (x & 63);
  }
  // Row y: the cells changed by the rule, written into `out` (the row's first cell at out[0]);
  // `unbridged(x)` gives the class of a grazing cell x that no floor patches bridge.
  template <class Unbridged>
  void close_row(int y, int G, int GO, int8_t* out, Unbridged unbridged) {
    const size_t row = static_cast<size_t>(y + pad_) * words_;
    const uint64_t* gz = bits_[kGrazing].data() + row;
    const uint64_t* sk = bits_[kSink].data() + row;
    const uint64_t* is = bits_[kIsland].data() + row;
    const uint64_t* fr = bits_[kFreeBit].data() + row;
    uint64_t *l = work_[0].data(), *r = work_[1].data(), *u = work_[2].data(), *d = work_[3].data();
    uint64_t *freed = work_[4].data(), *closed = work_[5].data();
    // A grazing cell between floors on both sides (along the row or the column) is free.
    near_in_row(bits_[kFloor], row, G, l, r);
    near_in_column(bits_[kFloor], y, G, d, u);
    for (int w = 1; w + 1 < words_; ++w) freed[w] = (gz[w] | sk[w]) & ((l[w] & r[w]) | (d[w] & u[w]));
    // A free cell (one freed just now too) between obstacles on both sides is an obstacle.
    for (int w = 1; w + 1 < words_; ++w) closed[w] = 0;
    if (GO > 0) {
      near_in_row(bits_[kObstacleBit], row, GO, l, r);
      near_in_column(bits_[kObstacleBit], y, GO, d, u);
      for (int w = 1; w + 1 < words_; ++w) closed[w] = (fr[w] | freed[w] | is[w]) & ((l[w] & r[w]) | (d[w] & u[w]));
    }
    for (int w = 1; w + 1 < words_; ++w) {
      const int x0 = (w - 1) * 64;
      for (uint64_t m = gz[w] & ~freed[w]; m; m &= m - 1) {  // not bridged
        const int x = x0 + __builtin_ctzll(m);
        out[x] = unbridged(x);
      }
      for (uint64_t m = sk[w] & ~freed[w]; m; m &= m - 1) out[x0 + __builtin_ctzll(m)] = kNegative;
      for (uint64_t m = is[w] & ~closed[w]; m; m &= m - 1) out[x0 + __builtin_ctzll(m)] = kUnknown;
      for (uint64_t m = freed[w] & ~closed[w]; m; m &= m - 1) out[x0 + __builtin_ctzll(m)] = kFree;
      for (uint64_t m = closed[w]; m; m &= m - 1) out[x0 + __builtin_ctzll(m)] = kObstacle;
    }
  }
  int rows() const { return ny_; }

 private:
  // left[x]: a bit within g cells to the left of x (x - g .. x - 1); right[x]: to the right.
  void near_in_row(const std::vector<uint64_t>& v, size_t row, int g, uint64_t* left, uint64_t* right) const {
    const uint64_t* r = v.data() + row;
    for (int w = 1; w + 1 < words_; ++w) {
      uint64_t a = 0, b = 0;
      for (int k = 1; k <= g; ++k) {
        a |= (r[w] << k) | (r[w - 1] >> (64 - k));  // bit x takes bit x - k
        b |= (r[w] >> k) | (r[w + 1] << (64 - k));  // bit x takes bit x + k
      }
      left[w] = a;
      right[w] = b;
    }
  }
  // below[x]: a bit in one of the g rows below row y; above[x]: above.
  void near_in_column(const std::vector<uint64_t>& v, int y, int g, uint64_t* below, uint64_t* above) const {
    for (int w = 1; w + 1 < words_; ++w) {
      uint64_t a = 0, b = 0;
      for (int k = 1; k <= g; ++k) {
        a |= v[static_cast<size_t>(y - k + pad_) * words_ + w];
        b |= v[static_cast<size_t>(y + k + pad_) * words_ + w];
      }
      below[w] = a;
      above[w] = b;
    }
  }

  std::vector<uint64_t> (&bits_)[6];
  std::vector<uint64_t> (&work_)[6];
  int ny_, pad_, words_;
};

// The box of cells that hold anything (blocks or observed space): the rest stays unknown, and a
// 400 x 400 map of an 8 x 6 m room is mostly the rest.  Rows come from kmin/kmax of the blocks.
struct Box {
  int x_lo, x_hi, y_lo, y_hi;
  bool empty() const { return x_lo > x_hi || y_lo > y_hi; }
};
Box occupied_box(const L& m, bool have_observed, int64_t kmin, int64_t kmax, size_t nb) {
  const int W = m.ni, H = m.nj;
  Box b{W, -1, kmax >= 0 ? static_cast<int>(kmin / W) : H, kmax >= 0 ? static_cast<int>(kmax / W) : -1};
  for (size_t i = 0; i < nb; ++i) {  // columns of the blocks
    const int64_t ci = static_cast<int64_t>(m.cell_i[i]) - m.min_i;
    if (ci >= 0 && ci < W) {
      b.x_lo = std::min(b.x_lo, static_cast<int>(ci));
      b.x_hi = std::max(b.x_hi, static_cast<int>(ci));
    }
  }
  if (have_observed) {
    for (int y = 0; y < H; ++y) {
      const float* row = m.observed_z_min.data() + static_cast<int64_t>(y) * W;
      bool any = false;
      for (int x = 0; x < W; ++x) any |= row[x] == row[x];  // vectorisable: no early exit
      if (!any) continue;
      b.y_lo = std::min(b.y_lo, y);
      b.y_hi = std::max(b.y_hi, y);
      int a = 0, e = W - 1;
      while (!(row[a] == row[a])) ++a;
      while (!(row[e] == row[e])) --e;
      b.x_lo = std::min(b.x_lo, a);
      b.x_hi = std::max(b.x_hi, e);
    }
  }
  return b;
}

// The same box, but a row of the observed band that is one NaN repeated (the map server's
// unexplored cells) is recognised by comparing the row with itself shifted by one cell, which is
// several times faster than testing every float.
Box occupied_box_fast(const L& m, bool have_observed, int64_t kmin, int64_t kmax, size_t nb) {
  const int W = m.ni, H = m.nj;
  Box b{W, -1, kmax >= 0 ? static_cast<int>(kmin / W) : H, kmax >= 0 ? static_cast<int>(kmax / W) : -1};
  for (size_t i = 0; i < nb; ++i) {
    const int64_t ci = static_cast<int64_t>(m.cell_i[i]) - m.min_i;
    if (ci >= 0 && ci < W) {
      b.x_lo = std::min(b.x_lo, static_cast<int>(ci));
      b.x_hi = std::max(b.x_hi, static_cast<int>(ci));
    }
  }
  if (!have_observed) return b;
  for (int y = 0; y < H; ++y) {
    const float* row = m.observed_z_min.data() + static_cast<int64_t>(y) * W;
    if (!(row[0] == row[0]) && std::memcmp(row, row + 1, sizeof(float) * (W - 1)) == 0) continue;
    int a = 0, e = W - 1;
    while (a < W && !(row[a] == row[a])) ++a;
    if (a == W) continue;
    while (!(row[e] == row[e])) --e;
    b.y_lo = std::min(b.y_lo, y);
    b.y_hi = std::max(b.y_hi, y);
    b.x_lo = std::min(b.x_lo, a);
    b.x_hi = std::max(b.x_hi, e);
  }
  return b;
}

void count_classes(NavGrid& g, const Box& b) {
  const int64_t ncells = static_cast<int64_t>(g.width) * g.height;
  // Counted in registers as we go (a histogram in memory is a store-to-load chain).
  int64_t n_free = 0, n_obstacle = 0, n_negative = 0;
  for (int y = b.y_lo; y <= b.y_hi; ++y) {
    const int8_t* out = g.classes.data() + static_cast<int64_t>(y) * g.width;
    for (int x = b.x_lo; x <= b.x_hi; ++x) {
      const int8_t c = out[x];
      n_free += c == kFree;
      n_obstacle += c == kObstacle;
      n_negative += c == kNegative;
    }
  }
  g.counts[kFree] = static_cast<int32_t>(n_free);
  g.counts[kObstacle] = static_cast<int32_t>(n_obstacle);
  g.counts[kNegative] = static_cast<int32_t>(n_negative);
  g.counts[kUnknown] = static_cast<int32_t>(ncells - n_free - n_obstacle - n_negative);
}

// ---------------------------------------------------------------------------------------------
// The single-level rule (GroundRule::kNominalFloor), as it was before the ground by reachability.
Box project_nominal(const L& m, const ProjectionParams& p, NavGrid& g, bool have_observed, bool require_flag) {
  const int64_t ncells = static_cast<int64_t>(m.ni) * m.nj;
  const size_t nb = static_cast<size_t>(std::max(0, m.nblocks));
  const float z0 = static_cast<float>(p.floor_z_m);
  const float step = static_cast<float>(p.step_height_m);
  const float robot = static_cast<float>(p.robot_size_m);
  const float support_max = z0 + step, deep = z0 - step;

  // Pass 1 over blocks: the support of each cell (classes[] marks an untraversable support).
  auto cell_of = [&](size_t b, int64_t& k) {
    const int64_t ci = static_cast<int64_t>(m.cell_i[b]) - m.min_i, cj = static_cast<int64_t>(m.cell_j[b]) - m.min_j;
    if (ci < 0 || cj < 0 || ci >= m.ni || cj >= m.nj || !std::isfinite(m.z[b]) || !std::isfinite(m.height[b]) ||
        m.height[b] < 0)
      return false;
    k = cj * m.ni + ci;
    return true;
  };
  int64_t kmin = ncells, kmax = -1;
  for (size_t b = 0; b < nb; ++b) {
    int64_t k;
    if (!cell_of(b, k)) {
      ++g.rejected_blocks;
      continue;
    }
    kmin = std::min(kmin, k);
    kmax = std::max(kmax, k);
    const float top = m.z[b];
    const bool patch = m.kind[b] == L::HORIZONTAL || m.height[b] <= step;
    if (patch && top <= support_max && !(top <= g.floor_z[k])) {  // highest support so far (NaN-safe)
      g.floor_z[k] = top;
      const bool trav = (m.flags[b] & L::TRAVERSABLE) != 0;
      g.classes[k] = (require_flag && !trav) ? kUntraversableMark : kUnknown;
    }
  }

  // Pass 2 over blocks: anything in the band above the cell's reference.
  for (size_t b = 0; b < nb; ++b) {
    int64_t k;
    if (!cell_of(b, k)) continue;
    const float s = g.floor_z[k];
    const float r = (s >= deep) ? s : z0;  // NaN s -> nominal floor
    const float top = m.z[b], bottom = m.z[b] - m.height[b];
    if (top > r + step && bottom < r + robot) g.classes[k] = kObstacle;
  }

  // Pass 3 over cells: the other classes from the support, the observed band and, for a floor,
  // its 4-neighbours' floors (a drop edge: a neighbour more than a step higher).  Written as
  // selects, not branches: the classes change cell to cell where the map is interesting.
  const int W = g.width, H = g.height;
  const Box box = occupied_box(m, have_observed, kmin, kmax, nb);
  const float* fz = g.floor_z.data();
  std::vector<float> nan_row(static_cast<size_t>(W) + 2, kNaN);
  int8_t* cls = g.classes.data();  // a local pointer: int8 stores would alias g.classes' own
  for (int y = box.y_lo; y <= box.y_hi; ++y) {
    const float* row = fz + static_cast<int64_t>(y) * W;
    const float* up = y + 1 < H ? row + W : nan_row.data();
    const float* down = y > 0 ? row - W : nan_row.data();
    const float* seen = have_observed ? m.observed_z_min.data() + static_cast<int64_t>(y) * W : nan_row.data();
    int8_t* out = cls + static_cast<int64_t>(y) * W;
    for (int x = box.x_lo; x <= box.x_hi; ++x) {
      const float s = row[x];
      const float left = x > 0 ? row[x - 1] : kNaN, right = x + 1 < W ? row[x + 1] : kNaN;
      const float lim = s + step;  // NaN compares false
      const bool edge = (left > lim) | (right > lim) | (up[x] > lim) | (down[x] > lim);
      const int8_t c0 = out[x];
      const float lo = seen[x];
      // A beam that went more than a step below the support, or below the nominal floor band,
      // passed beside it: the "floor" only covers part of the cell (a pit's rim, the top edge of
      // a wall face), and the cell holds a drop.
      const bool drop_inside = lo < std::max(s - step, deep);
      const int8_t on_floor =
          (s < deep) | drop_inside | edge ? kNegative : (c0 == kUntraversableMark ? kObstacle : kFree);
      // No support: a beam below the floor is a hole; one down to the floor band without a hit
      // is a grazing floor between scan lines; otherwise the floor was not seen.
      const int8_t no_floor = lo < deep ? kNegative : (lo <= support_max ? kGrazingMark : kUnknown);
      out[x] = c0 == kObstacle ? int8_t{kObstacle} : (s == s ? on_floor : no_floor);
    }
  }
  if (!box.empty()) {
    close_scan_gaps(
        g, p, [fz, deep, support_max](int, int, int64_t k) { return fz[k] >= deep && fz[k] <= support_max; },
        [](int, int, int64_t) { return true; }, box.x_lo, box.x_hi, box.y_lo, box.y_hi);
    count_classes(g, box);
  } else {
    count_classes(g, Box{0, -1, 0, -1});
  }
  return box;
}

// ---------------------------------------------------------------------------------------------
// The ground by reachability (GroundRule::kReachable), the rule at the top of projection.h.
//
// It works on the bbox of the cells that hold anything, padded by kPad empty cells on every side
// (no blocks, never observed) so that neighbours, slope windows and walks need no bounds checks:
// an empty cell stops all of them.
class Reachability {
 public:
  Reachability(const L& m, const ProjectionParams& p, NavGrid& g, bool have_observed, bool require_flag)
      : m_(m),
        p_(p),
        g_(g),
        s_(g.scratch),
        have_observed_(have_observed),
        require_flag_(require_flag),
        step_(static_cast<float>(p.step_height_m)),
        robot_(static_cast<float>(p.robot_size_m)) {}

  // Returns the box of the grid it wrote (empty when the grid failed).
  Box run();

 private:
  static constexpr int kPad = 3;  // the slope window's reach
  // Range noise in front of a wall: blocks of at most kWeakHits hits beside a vertical block of at
  // least kWallHits that spans their height.
  static constexpr uint16_t kWeakHits = 2, kWallHits = 5;
  // A weak patch (at most kWeakHits hits) continues the ground only within this of its level.
  static constexpr float kWeakStep = 0.03f;
  // A wall's top continued by a surface patch beside it within this is a level.
  static constexpr float kCap = 0.02f;
  // Hits in cells side by side within this of one height are one surface's (not a face's spill).
  static constexpr float kSameHeight = 0.02f;
  // A weak patch with beams more than this below it in its cell floats.
  static constexpr float kFloatBelow = 0.015f;
  // The robot's ground is at least this far below its sensor.
  static constexpr float kMinMount = 0.3f;
  // A cell the ground was carried through is free when its beams stayed above the ground less this
  // (the ground's own noise: a patch's mean is good to a few millimetres).
  static constexpr float kGrazeBelow = 0.01f;
  // ... down to within this above it: they ended on it.
  static constexpr float kTouch = 0.02f;
  // ... and a drop where they went below it by more than this (a shadow behind an edge sinks fast).
  static constexpr float kSinkDeep = 0.03f;
  // Per cell state bits.
  enum : uint8_t {
    kStandLevel = 1,  // a place to stand reached at one of the cell's own levels
    kStandGraze = 2,  // a place to stand reached through the cell at a carried level (no own level)
    kBlocked = 4,     // a level reached with something in its band (or steep, or without the flag)
    kRim = 8,         // a level reached with a beam more than a step below it in the cell
    kFootprint = 16,  // the robot's own footprint
    kSink = 32,       // carried through, but its beams went below the level carried: over an edge?
    kUnseen = 64,     // carried across though never seen at the level carried (stays unknown)
    kOverhang = 128,  // an obstacle of surface patches only above the band's bottom (a table top)
  };
  // Node.block: a level of the cell (>= 0), carried through a grazing cell (kGraze), or carried
  // across a cell never seen at that level, the hops so far encoded below kUnseenBase.
  static constexpr int32_t kGraze = -1, kUnseenBase = -2;
  static constexpr int kUnseenHops = 8, kShadowHops = 40;
  static constexpr uint8_t kGrazedNever = 3;  // seen_grazing of the padding
  static constexpr uint8_t kStand = kStandLevel | kStandGraze | kFootprint;

  using Node = NavGrid::Scratch::Node;

  // Grid cell (x, y) <-> padded local index.
  int local(int x, int y) const { return (y - box_.y_lo + kPad) * pitch_ + (x - box_.x_lo + kPad); }
  int grid_x(int l) const { return l % pitch_ - kPad + box_.x_lo; }
  int grid_y(int l) const { return l / pitch_ - kPad + box_.y_lo; }
  bool in_box(int x, int y) const { return x >= box_.x_lo && x <= box_.x_hi && y >= box_.y_lo && y <= box_.y_hi; }
  // Something reaches into the band (z + step, z + robot) of cell l.
  bool blocked_at(int l, float z) const {
    const auto* b = s_.blocks.data();
    for (int i = s_.cell_start[l], e = s_.cell_start[l + 1]; i < e; ++i)
      if (b[i].top > z + step_ && b[i].bottom < z + robot_) return true;
    return false;
  }
  // Some block of cell l overlaps [lo, hi].
  bool overlaps(int l, float lo, float hi) const {
    const auto* b = s_.blocks.data();
    for (int i = s_.cell_start[l], e = s_.cell_start[l + 1]; i < e; ++i)
      if (b[i].bottom <= hi && b[i].top >= lo) return true;
    return false;
  }
  // Everything of cell l in the band above z is a surface patch hovering over z + step: a table
  // top, a shelf, a canopy (what closes a scan-line gap), not a wall, a leg or a box.
  bool overhang(int l, float z) const {
    const auto* b = s_.blocks.data();
    bool any = false;
    for (int i = s_.cell_start[l], e = s_.cell_start[l + 1]; i < e; ++i) {
      if (!(b[i].top > z + step_ && b[i].bottom < z + robot_)) continue;
      if (b[i].top - b[i].bottom > step_ || !(b[i].bottom > z + step_)) return false;
      any = true;
    }
    return any;
  }
  // Every block of cell l overlapping [lo, hi] has at most kWeakHits hits.
  bool weak_at(int l, float lo, float hi) const {
    const auto* b = s_.blocks.data();
    for (int i = s_.cell_start[l], e = s_.cell_start[l + 1]; i < e; ++i)
      if (b[i].bottom <= hi && b[i].top >= lo && b[i].hits > kWeakHits) return false;
    return true;
  }
  bool below(int l, float z) const {  // some block's top lower than z
    const auto* b = s_.blocks.data();
    for (int i = s_.cell_start[l], e = s_.cell_start[l + 1]; i < e; ++i)
      if (b[i].top < z) return true;
    return false;
  }

  void fail(GridStatus st, const std::string& why);
  void build();
  bool seed();
  void push(int cell, int block, int parent, float z) { s_.queue.push_back({cell, block, parent, z}); }
  void start();
  void grow(size_t from);
  void expand(int n, float z, size_t from, int hops, bool levels_only = false);
  bool islands() const;
  float stack_top(int n, float z) const;
  void cross_unseen();
  int mark_steep();
  void repair();
  void fill_reference();
  bool drop_edge(int l, float z, bool own_level = false) const;
  bool lands(int gx, int gy, float z) const;
  void classify();

  const L& m_;
  const ProjectionParams& p_;
  NavGrid& g_;
  NavGrid::Scratch& s_;
  bool have_observed_, require_flag_;
  float step_, robot_;
  Box box_{0, -1, 0, -1};
  int nbx_ = 0, nby_ = 0, pitch_ = 0, nloc_ = 0;
  int rx_ = -1, ry_ = -1;     // the robot's cell (grid), when there is a pose
  float zr_ = kNaN;           // the robot's ground
  float sensor_z_ = kNaN;     // the sensor's height (the highest beam over the robot), if the map says
  bool defer_unseen_ = true;  // the first growth keeps its crossings into the unseen for later
};

void Reachability::fail(GridStatus st, const std::string& why) {
  box_ = Box{0, -1, 0, -1};  // nothing of the grid left written
  g_.status = st;
  g_.status_detail = why;
  std::fill(g_.classes.begin(), g_.classes.end(), int8_t{kUnknown});
  std::fill(g_.floor_z.begin(), g_.floor_z.end(), kNaN);
  g_.counts = {static_cast<int32_t>(g_.classes.size()), 0, 0, 0};
  g_.robot_ground_z = kNaN;
}

// The bbox, and the blocks of each cell consecutively (a counting sort: the wire order puts a
// cell's blocks together, but nothing forces a hostile sender to).
void Reachability::build() {
  const size_t nb = static_cast<size_t>(std::max(0, m_.nblocks));
  const int64_t ncells = static_cast<int64_t>(m_.ni) * m_.nj;
  s_.block_cell.resize(nb);  // the block's grid column, then its local index; -1 when refused
  s_.cell_fill.resize(nb);   // the block's grid row
  int64_t kmin = ncells, kmax = -1;
  for (size_t b = 0; b < nb; ++b) {
    const int64_t ci = static_cast<int64_t>(m_.cell_i[b]) - m_.min_i,
                  cj = static_cast<int64_t>(m_.cell_j[b]) - m_.min_j;
    if (ci < 0 || cj < 0 || ci >= m_.ni || cj >= m_.nj || !std::isfinite(m_.z[b]) || !std::isfinite(m_.height[b]) ||
        m_.height[b] < 0) {
      ++g_.rejected_blocks;
      s_.block_cell[b] = -1;
      continue;
    }
    const int64_t k = cj * m_.ni + ci;
    s_.block_cell[b] = static_cast<int32_t>(ci);
    s_.cell_fill[b] = static_cast<int32_t>(cj);
    kmin = std::min(kmin, k);
    kmax = std::max(kmax, k);
  }
  box_ = occupied_box_fast(m_, have_observed_, kmin, kmax, nb);
  if (p_.has_pose) {  // the robot's footprint belongs to the grid even where nothing was seen
    const double cs = m_.cell_size_m;
    const int r = static_cast<int>(std::ceil(p_.footprint_radius_m / cs));
    const double fx = std::floor((p_.robot_x_m - g_.x_min_m) / cs), fy = std::floor((p_.robot_y_m - g_.y_min_m) / cs);
    rx_ = fx >= 0 && fx < m_.ni ? static_cast<int>(fx) : -1;
    ry_ = fy >= 0 && fy < m_.nj ? static_cast<int>(fy) : -1;
    if (rx_ >= 0 && ry_ >= 0) {
      box_.x_lo = std::max(0, std::min(box_.x_lo, rx_ - r));
      box_.x_hi = std::min(m_.ni - 1, std::max(box_.x_hi, rx_ + r));
      box_.y_lo = std::max(0, std::min(box_.y_lo, ry_ - r));
      box_.y_hi = std::min(m_.nj - 1, std::max(box_.y_hi, ry_ + r));
    }
  }
  if (box_.empty()) {
    nbx_ = nby_ = pitch_ = nloc_ = 0;
    return;
  }
  nbx_ = box_.x_hi - box_.x_lo + 1;
  nby_ = box_.y_hi - box_.y_lo + 1;
  pitch_ = nbx_ + 2 * kPad;
  nloc_ = pitch_ * (nby_ + 2 * kPad);
  s_.cell_start.assign(static_cast<size_t>(nloc_) + 1, 0);
  int32_t* start = s_.cell_start.data();
  for (size_t b = 0; b < nb; ++b) {
    if (s_.block_cell[b] < 0) continue;
    const int l = local(s_.block_cell[b], s_.cell_fill[b]);
    s_.block_cell[b] = l;
    ++start[l + 1];
  }
  for (int l = 0; l < nloc_; ++l) start[l + 1] += start[l];
  s_.cell_fill.assign(s_.cell_start.begin(), s_.cell_start.end() - 1);
  s_.blocks.resize(static_cast<size_t>(start[nloc_]));
  auto* blocks = s_.blocks.data();
  // The walls (vertical blocks taller than a step, of kWallHits hits or more), each spanning from
  // a step above its bottom (lower down, a hit is the floor's as well) to kCap below its top.
  auto& walls = s_.walls;
  walls.clear();
  for (size_t b = 0; b < nb; ++b) {
    const int32_t l = s_.block_cell[b];
    if (l < 0) continue;
    const bool trav = (m_.flags[b] & L::TRAVERSABLE) != 0;
    const uint8_t support = !require_flag_ || trav;
    const uint16_t hits = static_cast<uint16_t>(std::clamp<int32_t>(m_.hits[b], 0, 65535));
    const bool vertical = m_.kind[b] == L::VERTICAL;
    const float top = m_.z[b], bottom = m_.z[b] - m_.height[b];
    blocks[s_.cell_fill[l]++] = {top, bottom, hits, vertical, 1, support, support, 0};
    if (vertical && hits >= kWallHits && top - bottom > step_) walls.push_back({l, bottom + step_, top - kCap});
  }
  s_.zmin.assign(nloc_, kNaN);
  if (have_observed_)
    for (int y = box_.y_lo; y <= box_.y_hi; ++y) {
      const float* src = m_.observed_z_min.data() + static_cast<int64_t>(y) * m_.ni + box_.x_lo;
      std::copy(src, src + nbx_, s_.zmin.data() + local(box_.x_lo, y));
    }
  const int nbr8[8] = {-1, 1, -pitch_, pitch_, -pitch_ - 1, -pitch_ + 1, pitch_ - 1, pitch_ + 1};
  // For the spill rule (below), per cell the hull of the spans of the walls near it: of its 8
  // neighbours or, far from the sensor, where a reading's noise reaches farther in front of the
  // face, of the cells within 3 sigma of the range noise (max(1 cm, 1 %), docs/design.md §3, from
  // the sensor's position; at most kPad).
  auto& wall_lo = s_.ref;  // reused here; fill_reference() sets it later
  auto& wall_hi = s_.levels;
  wall_lo.assign(nloc_, kNaN);
  wall_hi.assign(nloc_, kNaN);
  // Beside a wall (one of its 8 neighbours): every hit or two in its span is spill; farther out
  // (or in front of a face of hits a cell) only one with hits at its height in fewer than two of
  // the cells around it: a shelf's board, a table top's line far away is such hits too, side by
  // side at one height.
  auto& beside_wall = s_.reset;  // reused here; repair() sets it later
  beside_wall.assign(nloc_, 0);
  {
    const float cs = static_cast<float>(m_.cell_size_m);
    const float sx = static_cast<float>((p_.robot_x_m - g_.x_min_m) / cs) - 0.5f,
                sy = static_cast<float>((p_.robot_y_m - g_.y_min_m) / cs) - 0.5f;
    for (const auto& w : walls) {
      int R = 1;
      if (p_.has_pose) {
        const float dx = static_cast<float>(grid_x(w.cell)) - sx, dy = static_cast<float>(grid_y(w.cell)) - sy;
        const float sigma = std::max(0.01f, 0.01f * cs * std::sqrt(dx * dx + dy * dy));
        R = std::clamp(static_cast<int>(std::ceil(3 * sigma / cs)), 1, kPad);
      }
      for (int dy = -R; dy <= R; ++dy)
        for (int dx = -R; dx <= R; ++dx) {
          const int n = w.cell + dy * pitch_ + dx;
          if (n == w.cell) continue;
          if (!(w.lo >= wall_lo[n])) wall_lo[n] = w.lo;
          if (!(w.hi <= wall_hi[n])) wall_hi[n] = w.hi;
          if (std::max(std::abs(dx), std::abs(dy)) == 1) beside_wall[n] = 1;
        }
    }
    // Far from the sensor a wall's face is seen a hit or two per cell and height: a cell of at
    // least three patches above a step over its lowest, of kWallHits hits in all, is such a face
    // for the cells in front of it (nearer the sensor; the cells of the face itself, the farthest
    // of its hits, stay).
    if (p_.has_pose)
      for (size_t b = 0; b < nb; ++b) {  // the cells with blocks (bit 1 of beside_wall: done)
        const int32_t l = s_.block_cell[b];
        if (l < 0 || (beside_wall[l] & 2)) continue;
        beside_wall[l] |= 2;
        const int b0 = start[l], b1 = start[l + 1];
        if (b1 - b0 < 3) continue;
        float lo = blocks[b0].bottom, hi = -std::numeric_limits<float>::infinity();
        for (int i = b0 + 1; i < b1; ++i) lo = std::min(lo, blocks[i].bottom);
        int patches = 0, hits = 0;
        for (int i = b0; i < b1; ++i)
          if (blocks[i].bottom > lo + step_) ++patches, hits += blocks[i].hits, hi = std::max(hi, blocks[i].top);
        if (patches < 3 || hits < kWallHits) continue;
        const float vx = static_cast<float>(grid_x(l)) - sx, vy = static_cast<float>(grid_y(l)) - sy;
        const float sigma = std::max(0.01f, 0.01f * cs * std::sqrt(vx * vx + vy * vy));
        const int R = std::clamp(static_cast<int>(std::ceil(3 * sigma / cs)), 1, kPad);
        const float flo = lo + step_, fhi = hi - kCap;
        for (int dy = -R; dy <= R; ++dy)
          for (int dx = -R; dx <= R; ++dx) {
            if (!(dx * vx + dy * vy < 0)) continue;  // not in front
            const int n = l + dy * pitch_ + dx;
            if (!(flo >= wall_lo[n])) wall_lo[n] = flo;
            if (!(fhi <= wall_hi[n])) wall_hi[n] = fhi;
          }
      }
  }
  for (int l = 0; l < nloc_; ++l) {
    const int e = start[l + 1];
    if (start[l] == e) continue;
    for (int i = start[l]; i < e; ++i) {
      auto& bi = blocks[i];
      const float z = bi.top;
      if (bi.hits <= kWeakHits) {
        // The spill rule: a hit or two next to a wall's face, at a height the face covers (above
        // the floor's band, below its top), is the wall's range noise (a short reading lands in
        // front of the face): no level, no obstacle of its own.  (At the face's top it is the top
        // of what the face belongs to: a box's lid.)
        if (wall_lo[l] <= z && z <= wall_hi[l]) {
          int same = 0;  // neighbours with a hit at its height
          if (!(beside_wall[l] & 1))
            for (int o = 0; o < 8 && same < 2; ++o) {
              const int n = l + nbr8[o];
              for (int j = start[n], f = start[n + 1]; j < f; ++j)
                if (std::fabs((blocks[j].top == blocks[j].top ? blocks[j].top : blocks[j].bottom) - z) <= kSameHeight) {
                  ++same;
                  break;
                }
            }
          if (same < 2) {
            // Out of every test (a NaN top compares false), never a seed; the bottom keeps the
            // height for its neighbours' same-height test.
            bi = {kNaN, z, bi.hits, 0, 0, 0, 0, 1};
            continue;
          }
        }
        // A patch of a hit or two that the cell's beams passed under is no level: beyond an edge,
        // the edge's own hits land a little past it and a little lower, and would lead the ground
        // down a false ramp into the shadow.  (Where beams end on a floor, nothing passes under.)
        if (!bi.vertical && s_.zmin[l] < z - kFloatBelow) bi.level = 0;
      }
      if (bi.top - bi.bottom > step_) {
        // The top of a block taller than a step is a level only where a surface patch beside it
        // continues it (a platform's edge, a ramp's side); elsewhere it is where the beams
        // stopped seeing a wall's face (from across a pit, its face is seen down from some height).
        bool capped = false;
        for (int o = 0; o < 4 && !capped; ++o) {
          const int n = l + nbr8[o];
          for (int j = start[n], f = start[n + 1]; j < f && !capped; ++j)
            capped = blocks[j].top - blocks[j].bottom <= step_ && std::fabs(blocks[j].top - z) <= kCap;
        }
        if (!capped) bi.level = 0;
      }
    }
    // Whether each level is a place to stand (its band clear), once, for the growth.  A cell of
    // one block has nothing above its level.
    for (int i = start[l]; i < e; ++i)
      blocks[i].stand = blocks[i].level && blocks[i].support && (e - start[l] == 1 || !blocked_at(l, blocks[i].top));
  }
  s_.state.assign(nloc_, 0);
  s_.seen_grazing.assign(nloc_, kGrazedNever);  // the padding is never entered ...
  for (int y = 0; y < nby_; ++y)                // ... the box is
    std::fill_n(s_.seen_grazing.data() + (y + kPad) * pitch_ + kPad, nbx_, uint8_t{0});
  s_.crossed.assign(s_.seen_grazing.begin(), s_.seen_grazing.end());
  s_.steep.assign(nloc_, 0);
  s_.ground.assign(nloc_, kNaN);
}

// The robot's ground z_r and the seeds of the growth (step 1).  False (and the grid failed) when
// there is nothing to stand on.
bool Reachability::seed() {
  s_.seeds.clear();
  const auto* blocks = s_.blocks.data();
  if (!p_.has_pose) {
    const float z0 = static_cast<float>(p_.floor_z_m);
    for (int l = 0; l < nloc_; ++l)
      for (int i = s_.cell_start[l], e = s_.cell_start[l + 1]; i < e; ++i)
        if (blocks[i].stand && std::fabs(blocks[i].top - z0) <= step_) s_.seeds.push_back({l, i, -1, blocks[i].top});
    if (s_.seeds.empty()) {
      fail(GridStatus::kNoGround, "no pose, and nothing to stand on within a step of floor_z");
      return false;
    }
    zr_ = z0;
    g_.status = GridStatus::kNoPose;
    g_.status_detail = "no robot pose: the ground is grown from every level within a step of floor_z";
    return true;
  }
  if (rx_ < 0 || ry_ < 0) {
    char why[160];
    std::snprintf(why, sizeof why, "the robot's pose (%.2f, %.2f) is outside the map's region", p_.robot_x_m,
                  p_.robot_y_m);
    fail(GridStatus::kOffMap, why);
    return false;
  }
  // Rings of cells outward from the robot: in each of kSectors directions, the places to stand
  // nearest to it vote.  The ground the robot stands on shows nearest in most directions, even
  // when a bench beside it is nearer on one side.
  constexpr int kSectors = 16;
  const int reach = std::max(1, static_cast<int>(std::ceil(p_.seed_radius_m / m_.cell_size_m)));
  auto& lev = s_.seed_levels;
  auto& lev_cell = s_.seed_cells;
  auto& lev_block = s_.seed_blocks;
  lev.clear();
  lev_cell.clear();
  lev_block.clear();
  std::vector<int> sector_of;  // per collected level
  int sector_ring[kSectors];
  std::fill(sector_ring, sector_ring + kSectors, -1);
  int voted = 0;
  // The sensor's height: the beams start there, so the highest point they passed in the robot's
  // cell and its neighbours.  The robot's ground lies well below it (a patch at about the
  // sensor's height is a wall seen level, not a floor).
  float sensor_z = kNaN;
  if (have_observed_)
    for (int y = std::max(0, ry_ - 1); y <= std::min(m_.nj - 1, ry_ + 1); ++y)
      for (int x = std::max(0, rx_ - 1); x <= std::min(m_.ni - 1, rx_ + 1); ++x) {
        const float v = m_.observed_z_max[static_cast<int64_t>(y) * m_.ni + x];
        if (v == v && !(v <= sensor_z)) sensor_z = v;
      }
  const float top_limit = sensor_z == sensor_z ? sensor_z - kMinMount : std::numeric_limits<float>::infinity();
  sensor_z_ = sensor_z;
  // Nearest first, until every direction voted or, once one did, a metre farther out (the
  // directions behind the sensor never see the floor).
  int first_vote = -1;
  const int beyond = static_cast<int>(std::ceil(1.0 / m_.cell_size_m));
  for (int d = 0; d <= reach && voted < kSectors && (first_vote < 0 || d <= first_vote + beyond); ++d) {
    for (int y = ry_ - d; y <= ry_ + d; ++y) {
      const bool edge_row = y == ry_ - d || y == ry_ + d;
      for (int x = rx_ - d; x <= rx_ + d; x += (edge_row || d == 0) ? 1 : 2 * d) {
        if (!in_box(x, y)) continue;
        const int l = local(x, y);
        if (s_.cell_start[l] == s_.cell_start[l + 1]) continue;
        int sec = -1;
        for (int i = s_.cell_start[l], e = s_.cell_start[l + 1]; i < e; ++i)
          // A surface patch (a block no taller than a step): the top of a wall's face seen up to
          // some height is no place to stand.
          if (blocks[i].stand && blocks[i].top - blocks[i].bottom <= step_ && blocks[i].top < top_limit) {
            if (sec < 0) {
              const float a = std::atan2(static_cast<float>(y - ry_), static_cast<float>(x - rx_));
              sec = std::min(kSectors - 1, static_cast<int>((a + static_cast<float>(M_PI)) *
                                                            (kSectors / (2 * static_cast<float>(M_PI)))));
              if (sector_ring[sec] >= 0 && sector_ring[sec] < d) break;  // this direction voted nearer
            }
            if (sector_ring[sec] < 0) sector_ring[sec] = d, ++voted;
            if (first_vote < 0) first_vote = d;
            lev.push_back(blocks[i].top);
            lev_cell.push_back(l);
            lev_block.push_back(i);
            sector_of.push_back(sec);
          }
      }
    }
  }
  if (lev.empty()) {
    char why[160];
    std::snprintf(why, sizeof why, "nothing to stand on seen within %.1f m of the robot's pose (%.2f, %.2f)",
                  p_.seed_radius_m, p_.robot_x_m, p_.robot_y_m);
    fail(GridStatus::kNoGround, why);
    return false;
  }
  // The robot's ground: the levels within one step of each other that the most directions voted
  // for (then the most levels, then the lower).
  auto& sorted = s_.seed_sorted;
  sorted.assign(lev.begin(), lev.end());
  std::sort(sorted.begin(), sorted.end());
  int best_sectors = -1;
  size_t best_a = 0, best_n = 0;
  for (size_t a = 0, b = 0; a < sorted.size(); ++a) {
    while (b < sorted.size() && sorted[b] - sorted[a] <= step_) ++b;
    uint32_t mask = 0;
    for (size_t i = 0; i < lev.size(); ++i)
      if (lev[i] >= sorted[a] && lev[i] <= sorted[b - 1]) mask |= 1u << sector_of[i];
    const int n_sec = __builtin_popcount(mask);
    if (n_sec > best_sectors || (n_sec == best_sectors && b - a > best_n))
      best_sectors = n_sec, best_n = b - a, best_a = a;
  }
  zr_ = sorted[best_a + best_n / 2];
  const float lo = sorted[best_a], hi = sorted[best_a + best_n - 1];
  if (blocked_at(local(rx_, ry_), zr_)) {
    char why[200];
    std::snprintf(why, sizeof why,
                  "the robot's own cell at (%.2f, %.2f) holds an obstacle at its ground %.2f m: a pose inside a wall "
                  "or an object",
                  p_.robot_x_m, p_.robot_y_m, zr_);
    fail(GridStatus::kNoGround, why);
    return false;
  }
  // Seeds: those levels of the cluster that a straight line from the robot reaches without
  // crossing an obstacle at z_r (from inside a wall, every floor is behind the wall's face).
  for (size_t i = 0; i < lev.size(); ++i) {
    if (lev[i] < lo || lev[i] > hi) continue;
    const int l = lev_cell[i];
    const int tx = grid_x(l), ty = grid_y(l);
    const int n = std::max(std::abs(tx - rx_), std::abs(ty - ry_));
    bool clear = true;
    for (int t = 1; t < n && clear; ++t) {  // the cells the segment passes, the end cells excluded
      const int x = rx_ + static_cast<int>(std::lround(static_cast<double>(t) * (tx - rx_) / n));
      const int y = ry_ + static_cast<int>(std::lround(static_cast<double>(t) * (ty - ry_) / n));
      if (blocked_at(local(x, y), zr_)) clear = false;
    }
    if (clear) s_.seeds.push_back({l, lev_block[i], -1, lev[i]});
  }
  if (s_.seeds.empty()) {
    char why[200];
    std::snprintf(why, sizeof why,
                  "every place to stand near the robot's pose (%.2f, %.2f) is behind an obstacle: a pose inside a "
                  "wall or outside the room",
                  p_.robot_x_m, p_.robot_y_m);
    fail(GridStatus::kNoGround, why);
    return false;
  }
  g_.status = GridStatus::kOk;
  g_.status_detail.clear();
  return true;
}

// Step 2 begins: the seeds and the robot's footprint in the queue.
void Reachability::start() {
  s_.queue.clear();
  for (const Node& n : s_.seeds) {
    if (s_.blocks[n.block].visited) continue;
    s_.blocks[n.block].visited = 1;
    s_.queue.push_back(n);
  }
  if (!p_.has_pose) return;
  // The footprint: the sensor never sees under the robot, but it stands there.  A footprint cell
  // with its own levels near z_r takes them; one without is ground at z_r.
  const double cs = m_.cell_size_m, r2 = p_.footprint_radius_m * p_.footprint_radius_m;
  const int r = static_cast<int>(std::ceil(p_.footprint_radius_m / cs));
  for (int y = ry_ - r; y <= ry_ + r; ++y)
    for (int x = rx_ - r; x <= rx_ + r; ++x) {
      if (!in_box(x, y)) continue;
      const double dx = g_.x_min_m + (x + 0.5) * cs - p_.robot_x_m, dy = g_.y_min_m + (y + 0.5) * cs - p_.robot_y_m;
      if (dx * dx + dy * dy > r2 && !(x == rx_ && y == ry_)) continue;
      const int l = local(x, y);
      bool own = false;
      for (int i = s_.cell_start[l], e = s_.cell_start[l + 1]; i < e; ++i)
        if (s_.blocks[i].level && std::fabs(s_.blocks[i].top - zr_) <= step_) {
          own = true;
          if (!s_.blocks[i].visited) {
            s_.blocks[i].visited = 1;
            push(l, i, -1, s_.blocks[i].top);
          }
        }
      if (!own && !blocked_at(l, zr_)) {
        s_.state[l] |= kFootprint;
        s_.seen_grazing[l] = 2;
        push(l, -1, -1, zr_);
      }
    }
}

// Step 2: breadth first from queue[from] on.
void Reachability::grow(size_t from) {
  const auto* blocks = s_.blocks.data();
  uint8_t* state = s_.state.data();
  const uint8_t* steep = s_.steep.data();
  float* ground = s_.ground.data();
  const float* zmin = s_.zmin.data();
  const float step = step_, zr = zr_;
  const int nbr[4] = {-1, 1, -pitch_, pitch_};
  for (size_t head = from; head < s_.queue.size(); ++head) {
    const Node nd = s_.queue[head];
    const int l = nd.cell;
    const float z = nd.z;
    const bool stand = (nd.block >= 0 ? blocks[nd.block].stand != 0 : !blocked_at(l, z)) && !steep[l];
    if (!stand || zmin[l] < z - step) {
      if (!(state[l] & (kStandLevel | kStandGraze | kBlocked | kRim | kSink))) ground[l] = z;
      state[l] |= stand ? kRim : kBlocked;
      continue;
    }
    if (nd.block <= kUnseenBase) {  // across a cell never seen near z: on, for a few cells
      state[l] |= kUnseen;
      const int hops = kUnseenBase - nd.block;
      for (int off : nbr) expand(l + off, z, head, hops + 1);
      continue;
    }
    // Carried through a cell without a hit: on the way down to the floor ahead (between two scan
    // lines, in front of the first, behind a low object) its beams stayed above the ground, and it
    // is ground.  Beams that went below the level carried passed where that ground would be: over
    // an edge, perhaps; the ground goes no further through it.
    if (nd.block < 0 && !(state[l] & kFootprint) && zmin[l] < z - kGrazeBelow) {
      if (!(state[l] & (kStandLevel | kStandGraze | kBlocked | kRim | kSink))) ground[l] = z;
      state[l] |= kSink;
      // ... but a neighbour's own level within a step is still ground: a far floor that sync's
      // tilt error put a centimetre or two below the level carried (its beams pass below it too).
      // Over an edge no such level lies beside the shadow.
      for (int off : nbr) expand(l + off, z, head, 0, true);
      continue;
    }
    // A place to stand: the cell keeps the one nearest the robot's ground (a bridge over a floor);
    // of a level of its own and one carried through it within a step of each other (one surface),
    // its own (a carried level stays at the height it came from: up a ramp seen a few hits per
    // cell, the foot's).
    const bool own = nd.block >= 0;
    const uint8_t had = state[l] & (kStandLevel | kStandGraze);
    if (!had)
      ground[l] = z;
    else if (own != ((had & kStandLevel) != 0) && std::fabs(z - ground[l]) <= step) {
      if (own) ground[l] = z;
    } else if (std::fabs(z - zr) < std::fabs(ground[l] - zr))
      ground[l] = z;
    state[l] |= own ? kStandLevel : kStandGraze;
    for (int off : nbr) expand(l + off, z, head, 0);
  }
}

// From a place to stand at z (or a cell crossed `hops` cells into the unseen) to cell n: its
// levels within z ± step; else through it at z when its beams came down to within a step of z
// without a hit (a floor between scan lines); else, when nothing of it was seen at or below
// z + step and nothing of it reaches into the band, across it: up to kShadowHops cells seen only
// above the band (the shadow of something tall), kUnseenHops never seen at all.  Ground the
// sensor saw apart from the rest (beyond a cabinet's shadow, under a shelf seen through its end)
// is still reached; the floor beyond a wall is not (the wall is in the band).  With levels_only, only
// its levels (from a cell whose beams went below the level carried).
[[gnu::always_inline]] inline void Reachability::expand(int n, float z, size_t from, int hops, bool levels_only) {
  auto* blocks = s_.blocks.data();
  const int* start = s_.cell_start.data();
  const float zm = s_.zmin[n], step = step_;
  const int32_t me = static_cast<int32_t>(from);
  bool level_near = false;
  for (int i = start[n], e = start[n + 1]; i < e; ++i) {
    auto& b = blocks[i];
    // A step needs more than a hit or two to stand on: a patch that weak continues the ground
    // only at about its height (a far floor's lines), not a step away (a pit wall's hit).
    const float dz = std::fabs(b.top - z);
    if (!b.level || !(dz <= step) || (dz > kWeakStep && b.hits <= kWeakHits)) continue;
    // A step down onto a patch the cell's beams passed under is a wall's face seen below an
    // edge, not a floor (on a floor the beams end).
    if (b.top < z - kFloatBelow && zm < b.top - kFloatBelow) continue;
    // A patch with more of the cell's blocks stacked on it, each less than a step above the one
    // below, is a piece of a face (a step's riser seen as a patch per scan line), not a level: one
    // stands on the stack's top, so it is reached only when that top is within a step too.
    if (e - start[n] > 1 && !(std::fabs(stack_top(n, b.top) - z) <= step)) continue;
    level_near = true;
    if (!b.visited) {
      b.visited = 1;
      push(n, i, me, b.top);
    }
  }
  if (level_near || levels_only) return;
  if (zm >= z - step_ && zm <= z + step_) {
    if (s_.seen_grazing[n]) return;
    s_.seen_grazing[n] = 1;
    push(n, kGraze, me, z);
  } else if (!(zm <= z + step_) && !s_.crossed[n] && hops < (zm == zm ? kShadowHops : kUnseenHops) &&
             !blocked_at(n, z)) {
    // (Its own flag: crossed at one level, it may still be ground at another, a dock's top whose
    // patches a later beam carved away.)
    s_.crossed[n] = 1;
    if (defer_unseen_)
      s_.frontier.push_back({n, kUnseenBase - hops, me, z});  // only if it is needed
    else
      push(n, kUnseenBase - hops, me, z);
  }
}

// The top of the blocks of cell n stacked on a surface at z: each starting less than a step above
// the top so far and reaching higher.
float Reachability::stack_top(int n, float z) const {
  const auto* blocks = s_.blocks.data();
  const int b0 = s_.cell_start[n], b1 = s_.cell_start[n + 1];
  for (bool grew = true; grew;) {
    grew = false;
    for (int i = b0; i < b1; ++i)
      if (blocks[i].top > z && blocks[i].bottom < z + step_) z = blocks[i].top, grew = true;
  }
  return z;
}

// Whether a place to stand is left that the growth did not reach.
// Only a level within a step of the frontier's levels can be reached across it (the crossing keeps
// its level): a table top never is.
bool Reachability::islands() const {
  float lo = std::numeric_limits<float>::infinity(), hi = -lo;
  for (const Node& n : s_.frontier) lo = std::min(lo, n.z), hi = std::max(hi, n.z);
  lo -= step_, hi += step_;
  const auto* blocks = s_.blocks.data();
  for (int l = 0; l < nloc_; ++l)
    if (!(s_.state[l] & (kStand | kBlocked | kRim)))
      for (int i = s_.cell_start[l], e = s_.cell_start[l + 1]; i < e; ++i)
        if (blocks[i].stand && blocks[i].top >= lo && blocks[i].top <= hi) return true;
  return false;
}

// The growth on, across the cells the first growth found never seen near its level.
void Reachability::cross_unseen() {
  defer_unseen_ = false;
  const size_t from = s_.queue.size();
  for (const Node& n : s_.frontier) s_.queue.push_back(n);
  s_.frontier.clear();
  grow(from);
}

// Step 3: the cells of the grown ground steeper than max_slope.  Returns how many.
int Reachability::mark_steep() {
  if (!(p_.max_slope_deg < 90.0)) return 0;
  const float lim = static_cast<float>(std::tan(p_.max_slope_deg * M_PI / 180.0) * m_.cell_size_m);
  const float lim2 = lim * lim, step = step_;
  const uint8_t* state = s_.state.data();
  const float* ground = s_.ground.data();
  // The rise per cell towards one side: the median of the rises between the next 3 cells that
  // stand on a level of their own, each within a step of the one before (the same surface).  A
  // ramp rises the same from cell to cell; a stair's tread is flat between its risers, and the
  // median of three does not see one riser.  With two rises, the smaller when they agree in sign,
  // else flat; with one, it; NaN when there is none.
  auto rise = [&](int l, int stride, float z) -> float {
    float d[3];
    int n = 0;
    for (float prev = z; n < 3; ++n) {
      const int c = l + (n + 1) * stride;
      if (!(state[c] & kStandLevel) || !(std::fabs(ground[c] - prev) <= step)) break;
      d[n] = ground[c] - prev;
      prev = ground[c];
    }
    if (n == 3) return std::max(std::min(d[0], d[1]), std::min(std::max(d[0], d[1]), d[2]));
    if (n == 2) return d[0] * d[1] > 0 ? (std::fabs(d[0]) < std::fabs(d[1]) ? d[0] : d[1]) : 0.0f;
    return n == 1 ? d[0] : kNaN;
  };
  // The smaller of the forward and backward rises when they agree in sign: a step's flat side
  // gives 0, a ramp its slope; a missing side counts as flat.
  auto grade = [&](int l, int stride, float z) -> float {
    const float f = rise(l, stride, z), b = -rise(l, -stride, z);
    return f * b > 0 ? std::min(std::fabs(f), std::fabs(b)) : 0.0f;
  };
  // A riser the map split: a cell standing on the top of a piece of a face (a vertical block),
  // between a lower and a higher neighbour more than a step apart (standing on levels of their own
  // or on ground carried through them: the floor in front of a riser is often a cell without a
  // hit).  Each rise is within a step, but the two make one riser too high to climb, which the
  // median above does not see.
  const auto* blocks = s_.blocks.data();
  auto on_a_face = [&](int l, float z) {
    for (int i = s_.cell_start[l], e = s_.cell_start[l + 1]; i < e; ++i)
      if (blocks[i].vertical && std::fabs(blocks[i].top - z) < 1e-3f) return true;
    return false;
  };
  uint8_t* steep = s_.steep.data();
  int candidates = 0, risers = 0;
  for (int y = 0; y < nby_; ++y) {
    const int l0 = (y + kPad) * pitch_ + kPad;
    for (int l = l0; l < l0 + nbx_; ++l) {
      if (!(state[l] & kStandLevel)) continue;
      const float z = ground[l];
      for (int stride : {1, pitch_}) {
        const int a = l - stride, c = l + stride;
        if (!(state[a] & kStand) || !(state[c] & kStand)) continue;
        const float lo = ground[a], hi = ground[c];
        if ((hi - z) * (z - lo) > 0 && std::fabs(hi - lo) > step && on_a_face(l, z)) {
          steep[l] = 3, ++risers;
          break;
        }
      }
      if (steep[l] == 3) continue;
      const float gx = grade(l, 1, z), gy = grade(l, pitch_, z);
      if (gx * gx + gy * gy > lim2) steep[l] = 2, ++candidates;
    }
  }
  if (candidates + risers == 0) return 0;
  // A slope too steep is a surface, not one cell: a candidate alone among its 8 neighbours is the
  // noise of the heights (or a patch the map placed wrong), and stays ground.
  int found = risers;
  const int nbr8[8] = {-1, 1, -pitch_, pitch_, -pitch_ - 1, -pitch_ + 1, pitch_ - 1, pitch_ + 1};
  for (int l = 0; l < nloc_; ++l) {
    if (steep[l] != 2) continue;
    bool pair = false;
    for (int o : nbr8) pair = pair || steep[l + o] >= 2;
    if (pair) steep[l] = 3, ++found;
  }
  for (int l = 0; l < nloc_; ++l) steep[l] = steep[l] == 3 ? 1 : 0;
  return found;
}

// The steep cells taken out of the grown ground: what the growth reached only through them is
// forgotten and grown again from the cells that remain, the steep cells now obstacles.
void Reachability::repair() {
  const size_t n = s_.queue.size();
  auto& tainted = s_.tainted;
  tainted.assign(n, 0);
  s_.reset.assign(nloc_, 0);
  uint8_t* reset = s_.reset.data();
  size_t beyond = 0;  // nodes reached through a steep cell, not in one
  for (size_t i = 0; i < n; ++i) {
    const Node& nd = s_.queue[i];
    tainted[i] = s_.steep[nd.cell] || (nd.parent >= 0 && tainted[nd.parent]);
    if (tainted[i]) reset[nd.cell] = 1;
    beyond += tainted[i] && !s_.steep[nd.cell];
  }
  if (beyond == 0) {  // nothing was reached through them: the steep cells just become obstacles
    for (int l = 0; l < nloc_; ++l)
      if (s_.steep[l]) s_.state[l] = (s_.state[l] & kFootprint) | kBlocked;
    return;
  }
  for (int l = 0; l < nloc_; ++l) {
    if (!reset[l]) continue;
    s_.state[l] &= kFootprint;
    s_.ground[l] = kNaN;
    s_.seen_grazing[l] = s_.state[l] & kFootprint ? 2 : 0;
    s_.crossed[l] = 0;
    for (int i = s_.cell_start[l], e = s_.cell_start[l + 1]; i < e; ++i) s_.blocks[i].visited = 0;
  }
  // Grown again from every node that stood in a cell kept next to a cell forgotten, and from the
  // seeds and footprint cells among the forgotten.
  s_.old_queue.swap(s_.queue);
  s_.queue.clear();
  for (size_t i = 0; i < n; ++i) {
    const Node& nd = s_.old_queue[i];
    const int l = nd.cell;
    if (reset[l]) {
      if (nd.parent < 0) {
        if (nd.block >= 0) {
          if (s_.blocks[nd.block].visited) continue;
          s_.blocks[nd.block].visited = 1;
        }
        push(l, nd.block, -1, nd.z);
      }
      continue;
    }
    if (reset[l - 1] || reset[l + 1] || reset[l - pitch_] || reset[l + pitch_]) push(l, nd.block, -1, nd.z);
  }
  grow(0);
}

// The reference level of the cells the growth did not reach: the ground of a place to stand
// carried across by two raster sweeps (forward, then back), the robot's ground where there is none.
void Reachability::fill_reference() {
  // From the places to stand only: a rim's level (the top of a pit's wall face, a little below
  // the floor) is no reference for the pit beside it.
  s_.ref.resize(nloc_);
  float* ref = s_.ref.data();
  for (int l = 0; l < nloc_; ++l) ref[l] = (s_.state[l] & kStand) ? s_.ground[l] : kNaN;
  const int P = pitch_;
  for (int l = P; l < nloc_; ++l) {  // selects, not branches: the carry is a chain anyway
    const float v = ref[l], a = ref[l - 1], b = ref[l - P];
    ref[l] = v == v ? v : (a == a ? a : b);
  }
  for (int l = nloc_ - P - 1; l >= 0; --l) {
    const float v = ref[l], a = ref[l + 1], b = ref[l + P];
    ref[l] = v == v ? v : (a == a ? a : (b == b ? b : zr_));
  }
}

// Step 4: a place to stand at z in cell l at the top of a drop.
bool Reachability::drop_edge(int l, float z, bool own_level) const {
  constexpr float kSink = 0.005f;  // a shadow's beams pass at least this far below the edge
  const int walk = std::max(1, p_.scan_gap_cells);
  const float* zmin = s_.zmin.data();
  const uint8_t* state = s_.state.data();
  const float* ground = s_.ground.data();
  const int dirs[4] = {1, -1, pitch_, -pitch_};
  for (int off : dirs) {
    const int n1 = l + off;
    if (state[n1] & kStand) {
      // Ground at our level: no drop this way, unless we stand on a level of our own and it is
      // only carried through (no level of its own): beyond a ramp's free side the first cell of
      // its shadow looks like a floor between scan lines, and the walk below tells.  (From a cell
      // carried through itself, the drop stays where the levels end: a pit's far rim.)
      const bool carried = (state[n1] & (kStandLevel | kFootprint)) == 0;
      if (std::fabs(ground[n1] - z) <= step_ &&
          (!(own_level && carried) || (!(zmin[n1] < z - kSink) && !below(n1, z - step_))))
        continue;  // (the second: the walk would stop at once)
      // A level of its own more than a step below (a carried level is only as good as the beams
      // through the cell: up a sparsely seen ramp it stays at the foot's height).
      if ((state[n1] & kStandLevel) && ground[n1] < z - step_) return true;
    }
    float prev = z;
    for (int i = 1, n = n1; i <= walk; ++i, n += off) {
      const bool deep = below(n, z - step_) || zmin[n] < z - step_;
      // Something at our level: no drop this way, unless it is a hit or two with beams more than a
      // step below them in the cell (our edge's range noise spilt over the drop).
      if (overlaps(n, z - step_, z + step_)) {
        if (deep && weak_at(n, z - step_, z + step_)) return true;
        break;
      }
      if (deep) return true;
      // Walk on only through a shadow: beams sinking steadily below z with no hit (a gap between
      // scan lines has its beams above z, so it stops here, and so does an empty padding cell).
      if (!(zmin[n] < z - kSink) || zmin[n] > prev + 0.002f) break;
      prev = zmin[n];
    }
  }
  return false;
}

// Whether the beams through grid cell (gx, gy) come down on a level within a step of z, or on a
// face standing on it, farther from the sensor (the robot's position) along their way, within
// scan_gap cells or where a straight beam from the sensor comes down, sinking nowhere more than a
// step below z before.
bool Reachability::lands(int gx, int gy, float z) const {
  if (!p_.has_pose) return false;
  const float cs = static_cast<float>(m_.cell_size_m);
  float ux = static_cast<float>(g_.x_min_m - p_.robot_x_m) + (gx + 0.5f) * cs;
  float uy = static_cast<float>(g_.y_min_m - p_.robot_y_m) + (gy + 0.5f) * cs;
  const float n2 = ux * ux + uy * uy;
  if (!(n2 > 0)) return false;
  const float inv = 1.0f / std::sqrt(n2);
  ux *= inv, uy *= inv;
  const auto* blocks = s_.blocks.data();
  // How far to look: scan_gap cells, or as far as a beam from the sensor passing this cell at its
  // lowest goes before it comes down to z (a beam over a box's top reaches the floor well
  // beyond the box's shadow's last cells), at most three times that.
  int reach = std::max(1, p_.scan_gap_cells);
  const float zc = s_.zmin[local(gx, gy)];
  if (sensor_z_ == sensor_z_ && zc == zc && zc > z && sensor_z_ > zc) {
    const float run = (zc - z) * std::sqrt(n2) / (sensor_z_ - zc);
    reach = std::clamp(static_cast<int>(std::ceil(run / cs)) + 1, reach, 3 * reach);
  }
  int px = gx, py = gy;
  for (int k = 1; k <= reach; ++k) {
    const int x = gx + static_cast<int>(std::floor(k * ux + 0.5f)),
              y = gy + static_cast<int>(std::floor(k * uy + 0.5f));
    if (x == px && y == py) continue;
    if (!in_box(x, y)) return false;
    px = x, py = y;
    const int l = local(x, y);
    if (s_.zmin[l] < z - step_) return false;  // the beams sink into a drop on the way
    for (int i = s_.cell_start[l], e = s_.cell_start[l + 1]; i < e; ++i) {
      if (blocks[i].level && std::fabs(blocks[i].top - z) <= step_) return true;
      // ... or end on a face rising from within a step of z (a wall's foot, a box): they passed
      // within a step over the ground, so nothing taller stands there.
      if (blocks[i].bottom <= z + step_ && blocks[i].top > z + step_) return true;
    }
  }
  return false;
}

// Steps 4 and 5: the classes of the bbox cells, then the scan-line gaps (step 6).
void Reachability::classify() {
  const uint8_t* state = s_.state.data();
  const float* ground = s_.ground.data();
  const float* ref = s_.ref.data();
  const float* zmin = s_.zmin.data();
  const int* start = s_.cell_start.data();
  const auto* blocks = s_.blocks.data();
  const float step = step_;
  const int G = std::max(0, p_.scan_gap_cells), GO = std::max(0, p_.obstacle_gap_cells);
  const bool bitwise = std::max(G, GO) < 64;  // the row-of-bits form of the scan-gap rule
  std::optional<RowBits> bits;
  if (bitwise) bits.emplace(s_.row_bits, s_.row_work, nbx_, nby_, std::max(G, GO));
  for (int y = 0; y < nby_; ++y) {
    int8_t* out = g_.classes.data() + static_cast<int64_t>(y + box_.y_lo) * g_.width + box_.x_lo;
    float* fz = g_.floor_z.data() + static_cast<int64_t>(y + box_.y_lo) * g_.width + box_.x_lo;
    const int l0 = (y + kPad) * pitch_ + kPad;
    for (int x = 0; x < nbx_; ++x) {
      const int l = l0 + x;
      const uint8_t st = state[l];
      // Nothing seen here: unknown, or an obstacle between overhangs (a table top's hole, step 6).
      const bool unseen = st == 0 && start[l] == start[l + 1] && !(zmin[l] == zmin[l]);
      int8_t c = unseen ? kIslandMark : kUnknown;
      if (unseen) {
        out[x] = c;
        if (bitwise) bits->set(RowBits::kIsland, x, y);
        continue;
      }
      if (st & kStand) {
        const float z = ground[l];
        fz[x] = z;
        // Inside the ground (all four neighbours standing within a step; for a level of its own,
        // on levels of their own: see drop_edge) there is no drop edge.
        const uint8_t solid = (st & kStandLevel) ? (kStandLevel | kFootprint) : kStand;
        const bool inside = (state[l - 1] & solid) && (state[l + 1] & solid) && (state[l - pitch_] & solid) &&
                            (state[l + pitch_] & solid) && std::fabs(ground[l - 1] - z) <= step &&
                            std::fabs(ground[l + 1] - z) <= step && std::fabs(ground[l - pitch_] - z) <= step &&
                            std::fabs(ground[l + pitch_] - z) <= step;
        if (st & kStandLevel)
          c = !inside && drop_edge(l, z, true) ? kNegative : kFree;
        else if (st & kFootprint)
          c = kFree;
        else if (!inside && drop_edge(l, z))
          c = kNegative;
        // Carried through with its beams down to the ground: they ended on it (the map's patch
        // there may have been carved away by a later beam grazing it), free.  With its beams
        // above the ground: free where they come down on it a little farther on (the floor ahead
        // of the first scan line, between two lines, behind a low object); else free only between
        // floor patches (step 6).
        else if (zmin[l] <= z + kTouch)
          c = kFree;
        else
          c = bitwise || !lands(x + box_.x_lo, y + box_.y_lo, z) ? kGrazingMark : kFree;  // lands: step 6
      } else if (st & kBlocked) {
        fz[x] = ground[l];
        c = kObstacle;
        if (overhang(l, ground[l])) s_.state[l] |= kOverhang;
      } else if (st & kRim) {
        fz[x] = ground[l];
        c = kNegative;
      } else if (st & kSink) {
        // Beams well below the level carried: free between floor patches (a dip of the beams),
        // else a drop.  Only a little below it (the carried level's own noise): free where the
        // beams land on the ground farther on, else free between floor patches.
        fz[x] = ground[l];
        const float z = ground[l];
        // The highest ground of a 4-neighbour less than a step below, that the beams came down
        // towards without going below it: the shadow of a step low enough to climb, over that
        // ground, not a drop.
        float lower = kNaN;
        for (int off : {1, -1, pitch_, -pitch_}) {
          const int nb = l + off;
          const float gn = ground[nb];
          if ((state[nb] & kStand) && gn < z - kSinkDeep && gn >= z - step && zmin[l] >= gn - kGrazeBelow &&
              !(gn <= lower))
            lower = gn;
        }
        if (drop_edge(l, z)) {
          c = kNegative;  // carried to the top of a drop (a ramp's free side)
        } else if (lower == lower) {
          s_.ground[l] = fz[x] = lower;
          c = zmin[l] <= lower + kTouch || (!bitwise && lands(x + box_.x_lo, y + box_.y_lo, lower)) ? kFree
                                                                                                    : kGrazingMark;
        } else {
          c = zmin[l] < z - kSinkDeep ? kSinkMark
                                      : (bitwise || !lands(x + box_.x_lo, y + box_.y_lo, z) ? kGrazingMark : kFree);
        }
      } else {
        const float r = ref[l];
        if (blocked_at(l, r)) {
          c = kObstacle;
          if (overhang(l, r)) s_.state[l] |= kOverhang;
        } else {
          float s = kNaN;  // the highest level at or below r + step
          for (int i = start[l], e = start[l + 1]; i < e; ++i)
            if (blocks[i].level && blocks[i].top <= r + step && !(blocks[i].top <= s)) s = blocks[i].top;
          fz[x] = s;
          // A place to stand at about r that nothing reached: not free; an obstacle between
          // obstacles (the floor under a table top seen as lines), else unknown (step 6).  With
          // beams more than a step below it beside it in the cell: a rim.
          // With no level (its beams ending in the band, on a table top whose hits the range noise
          // put in the next cells; or going under a table top to a floor patch too weak to stand
          // on): an obstacle between obstacles too, else unknown.
          if (s == s)
            c = s < r - step || zmin[l] < s - step ? kNegative : kIslandMark;
          else if (zmin[l] < r - step)
            c = kNegative;
          else
            c = kIslandMark;
        }
      }
      out[x] = c;
      if (bitwise) {
        if (st & (kStandLevel | kFootprint)) bits->set(RowBits::kFloor, x, y);
        if (c == kGrazingMark)
          bits->set(RowBits::kGrazing, x, y);
        else if (c == kSinkMark)
          bits->set(RowBits::kSink, x, y);
        else if (c == kIslandMark)
          bits->set(RowBits::kIsland, x, y);
        else if (c == kFree)
          bits->set(RowBits::kFreeBit, x, y);
        else if (c == kObstacle && (s_.state[l] & kOverhang))
          bits->set(RowBits::kObstacleBit, x, y);
      }
    }
  }
  if (bitwise) {
    // A grazing cell no floor patches bridge is free where its beams land on the ground farther on.
    for (int y = 0; y < nby_; ++y)
      bits->close_row(
          y, G, GO, g_.classes.data() + static_cast<int64_t>(y + box_.y_lo) * g_.width + box_.x_lo, [&](int x) {
            return lands(x + box_.x_lo, y + box_.y_lo, ground[(y + kPad) * pitch_ + x + kPad]) ? kFree : kUnknown;
          });
  } else {
    const uint8_t* stp = state;
    const int x0 = box_.x_lo - kPad, y0 = box_.y_lo - kPad, pitch = pitch_;
    close_scan_gaps(
        g_, p_,
        [stp, x0, y0, pitch](int x, int y, int64_t) {
          return (stp[(y - y0) * pitch + (x - x0)] & (kStandLevel | kFootprint)) != 0;
        },
        [stp, x0, y0, pitch](int x, int y, int64_t) { return (stp[(y - y0) * pitch + (x - x0)] & kOverhang) != 0; },
        box_.x_lo, box_.x_hi, box_.y_lo, box_.y_hi);
  }
  count_classes(g_, box_);
}

Box Reachability::run() {
  build();
  if (!seed()) return box_;
  if (nloc_ == 0) {  // no blocks, nothing observed (and no footprint): nothing to classify
    count_classes(g_, Box{0, -1, 0, -1});
    return box_;
  }
  s_.frontier.clear();
  defer_unseen_ = true;
  start();
  grow(0);
  // The slope is judged on the grown ground; the steep cells found are taken out once and the
  // ground grown again where it went through them.
  if (mark_steep() > 0) repair();
  // Places to stand the ground did not reach: across what was never seen near the ground's level
  // (step 2), once the rest is grown (most maps have none, and skip the search).
  if (!s_.frontier.empty() && islands()) cross_unseen();
  g_.steep_cells = static_cast<int>(std::count(s_.steep.begin(), s_.steep.end(), uint8_t{1}));
  g_.robot_ground_z = zr_;
  fill_reference();
  classify();
  return box_;
}

}  // namespace

const char* class_name(int8_t c) {
  switch (c) {
    case kUnknown:
      return "unknown";
    case kFree:
      return "free";
    case kObstacle:
      return "obstacle";
    case kNegative:
      return "negative";
    default:
      return "invalid";
  }
}

const char* status_name(GridStatus s) {
  switch (s) {
    case GridStatus::kOk:
      return "ok";
    case GridStatus::kNoPose:
      return "no pose";
    case GridStatus::kNoGround:
      return "no ground at the robot";
    case GridStatus::kOffMap:
      return "robot off the map";
  }
  return "invalid";
}

NavGrid project(const tiltmap_lcm::mls_block_list_t& m, const ProjectionParams& p) {
  NavGrid g;
  project_into(m, p, g);
  return g;
}

void project_into(const tiltmap_lcm::mls_block_list_t& m, const ProjectionParams& p, NavGrid& g) {
  if (!(std::isfinite(m.cell_size_m) && m.cell_size_m > 0)) throw ProjectionError("cell size must be positive");
  if (m.ni <= 0 || m.nj <= 0) throw ProjectionError("the map's region is empty");
  const int64_t ncells = static_cast<int64_t>(m.ni) * m.nj;
  if (ncells > kMaxCells) throw ProjectionError("the map's region has too many cells");
  if (!(std::isfinite(p.robot_size_m) && std::isfinite(p.step_height_m) && std::isfinite(p.floor_z_m) &&
        p.step_height_m >= 0 && p.robot_size_m > p.step_height_m))
    throw ProjectionError("robot_size must exceed step_height >= 0");
  if (p.ground == GroundRule::kReachable &&
      !(std::isfinite(p.max_slope_deg) && p.max_slope_deg > 0 && p.max_slope_deg <= 90 &&
        std::isfinite(p.footprint_radius_m) && p.footprint_radius_m >= 0 && p.footprint_radius_m <= 5 &&
        std::isfinite(p.seed_radius_m) && p.seed_radius_m > 0 && p.seed_radius_m <= 50 &&
        (!p.has_pose || (std::isfinite(p.robot_x_m) && std::isfinite(p.robot_y_m)))))
    throw ProjectionError("max_slope must be in (0, 90] deg, footprint and seed radii sensible, the pose finite");
  const size_t nb = static_cast<size_t>(std::max(0, m.nblocks));
  if (m.cell_i.size() < nb || m.cell_j.size() < nb || m.z.size() < nb || m.height.size() < nb || m.kind.size() < nb ||
      m.flags.size() < nb)
    throw ProjectionError("block arrays shorter than nblocks");
  const bool have_observed = m.ncells == ncells && m.observed_z_min.size() == static_cast<size_t>(ncells) &&
                             m.observed_z_max.size() == static_cast<size_t>(ncells);

  g.rejected_blocks = 0;
  g.resolution_m = m.cell_size_m;
  g.x_min_m = m.origin_x_m + m.min_i * m.cell_size_m;
  g.y_min_m = m.origin_y_m + m.min_j * m.cell_size_m;
  g.width = m.ni;
  g.height = m.nj;
  auto& sc = g.scratch;
  if (p.ground == GroundRule::kReachable && sc.dirty_width == m.ni && sc.dirty_height == m.nj &&
      g.classes.size() == static_cast<size_t>(ncells) && g.floor_z.size() == static_cast<size_t>(ncells)) {
    // The same grid as last time: only the box it wrote is not unknown / NaN.
    for (int y = sc.dirty_y_lo; y <= sc.dirty_y_hi; ++y) {
      const int64_t k0 = static_cast<int64_t>(y) * m.ni + sc.dirty_x_lo, n = sc.dirty_x_hi - sc.dirty_x_lo + 1;
      std::fill_n(g.classes.data() + k0, n, int8_t{kUnknown});
      std::fill_n(g.floor_z.data() + k0, n, kNaN);
    }
  } else {
    g.classes.assign(static_cast<size_t>(ncells), kUnknown);
    g.floor_z.assign(static_cast<size_t>(ncells), kNaN);
  }
  sc.dirty_width = m.ni;
  sc.dirty_height = m.nj;
  sc.dirty_x_lo = 0, sc.dirty_x_hi = m.ni - 1, sc.dirty_y_lo = 0, sc.dirty_y_hi = m.nj - 1;  // until known
  g.status = GridStatus::kOk;
  g.status_detail.clear();
  g.steep_cells = 0;
  g.robot_ground_z = kNaN;

  const bool require_flag = p.traversable == TraversableRule::kRequire ||
                            (p.traversable == TraversableRule::kAuto && map_has_traversable_flags(m));
  Box written{0, m.ni - 1, 0, m.nj - 1};
  if (p.ground == GroundRule::kNominalFloor) {
    written = project_nominal(m, p, g, have_observed, require_flag);
    g.robot_ground_z = static_cast<float>(p.floor_z_m);
  } else {
    written = Reachability(m, p, g, have_observed, require_flag).run();
  }
  sc.dirty_x_lo = written.x_lo, sc.dirty_x_hi = written.x_hi, sc.dirty_y_lo = written.y_lo,
  sc.dirty_y_hi = written.y_hi;
}

}  // namespace tiltmap::projection2d
