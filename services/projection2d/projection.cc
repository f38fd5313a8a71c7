#include "projection.h"

#include <algorithm>
#include <cmath>
#include <limits>

namespace tiltmap::projection2d {
namespace {

constexpr float kNaN = std::numeric_limits<float>::quiet_NaN();

bool map_has_traversable_flags(const tiltmap_lcm::mls_block_list_t& m) {
  for (int8_t f : m.flags)
    if (f & tiltmap_lcm::mls_block_list_t::TRAVERSABLE) return true;
  return false;
}

constexpr CellClass kUntraversableMark = static_cast<CellClass>(4);  // a support without the TRAVERSABLE flag (pass 1 -> 3)
constexpr CellClass kGrazingMark = static_cast<CellClass>(5);       // no support, beams down to the floor band (pass 3 -> 4)

// Pass 4: the gaps between scan lines.  Far from the sensor the lines of one sweep lie several
// cells apart on the floor and on a table top.  A grazing cell (beams down to the floor band, no
// hit) is free only between floor-level supports at most scan_gap cells away on both sides along
// a row or a column (else it is unknown: the shadow behind a drop edge looks the same); a free cell
// between obstacles at most obstacle_gap cells away on both sides is an obstacle (a table top seen
// as lines; a robot cannot pass a gap of 2 * obstacle_gap - 1 cells anyway).
void close_scan_gaps(NavGrid& g, const ProjectionParams& p, float support_max, float deep, int x_lo, int x_hi,
                     int y_lo, int y_hi) {
  const int W = g.width, G = std::max(0, p.scan_gap_cells), GO = std::max(0, p.obstacle_gap_cells);
  const int nx = x_hi - x_lo + 1, ny = y_hi - y_lo + 1;
  const size_t n = static_cast<size_t>(nx) * ny;
  int8_t* cls = g.classes.data();
  const float* fz = g.floor_z.data();
  // Per bbox cell: bit0 floor-level support, bit1 obstacle (before any change); distances in rows
  // to the nearest such cell below (capped).
  std::vector<uint8_t> bits(n), below_f(n), below_o(n);
  constexpr int kFar = 1 << 20;
  std::vector<int> last_f(nx, -kFar), last_o(nx, -kFar);
  for (int y = y_lo; y <= y_hi; ++y) {
    for (int x = x_lo; x <= x_hi; ++x) {
      const int64_t k = static_cast<int64_t>(y) * W + x;
      const size_t b = static_cast<size_t>(y - y_lo) * nx + (x - x_lo);
      const bool f = fz[k] >= deep && fz[k] <= support_max, o = cls[k] == kObstacle;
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
      if (c == kGrazingMark) {
        const bool across = left_f[i] <= G && right_f[i] <= G;
        const bool along = below_f[row0 + i] <= G && next_f[i] - y <= G;
        c = (across || along) ? kFree : kUnknown;
      }
      if (c == kFree && GO > 0) {
        const bool across = left_o[i] <= GO && right_o[i] <= GO;
        const bool along = below_o[row0 + i] <= GO && next_o[i] - y <= GO;
        if (across || along) c = kObstacle;
      }
      out[i] = c;
    }
    for (int i = 0; i < nx; ++i) {
      if (rb[i] & 1) next_f[i] = y;
      if (rb[i] & 2) next_o[i] = y;
    }
  }
}

}  // namespace

const char* class_name(int8_t c) {
  switch (c) {
    case kUnknown: return "unknown";
    case kFree: return "free";
    case kObstacle: return "obstacle";
    case kNegative: return "negative";
    default: return "invalid";
  }
}

NavGrid project(const tiltmap_lcm::mls_block_list_t& m, const ProjectionParams& p) {
  NavGrid g;
  project_into(m, p, g);
  return g;
}

void project_into(const tiltmap_lcm::mls_block_list_t& m, const ProjectionParams& p, NavGrid& g) {
  using L = tiltmap_lcm::mls_block_list_t;
  if (!(std::isfinite(m.cell_size_m) && m.cell_size_m > 0))
    throw ProjectionError("cell size must be positive");
  if (m.ni <= 0 || m.nj <= 0) throw ProjectionError("the map's region is empty");
  const int64_t ncells = static_cast<int64_t>(m.ni) * m.nj;
  if (ncells > kMaxCells) throw ProjectionError("the map's region has too many cells");
  if (!(std::isfinite(p.robot_size_m) && std::isfinite(p.step_height_m) && std::isfinite(p.floor_z_m) &&
        p.step_height_m >= 0 && p.robot_size_m > p.step_height_m))
    throw ProjectionError("robot_size must exceed step_height >= 0");
  const size_t nb = static_cast<size_t>(std::max(0, m.nblocks));
  if (m.cell_i.size() < nb || m.cell_j.size() < nb || m.z.size() < nb || m.height.size() < nb ||
      m.kind.size() < nb || m.flags.size() < nb)
    throw ProjectionError("block arrays shorter than nblocks");
  const bool have_observed = m.ncells == ncells && m.observed_z_min.size() == static_cast<size_t>(ncells) &&
                             m.observed_z_max.size() == static_cast<size_t>(ncells);

  g.rejected_blocks = 0;
  g.resolution_m = m.cell_size_m;
  g.x_min_m = m.origin_x_m + m.min_i * m.cell_size_m;
  g.y_min_m = m.origin_y_m + m.min_j * m.cell_size_m;
  g.width = m.ni;
  g.height = m.nj;
  g.classes.assign(static_cast<size_t>(ncells), kUnknown);
  g.floor_z.assign(static_cast<size_t>(ncells), kNaN);

  const bool require_flag = p.traversable == TraversableRule::kRequire ||
                            (p.traversable == TraversableRule::kAuto && map_has_traversable_flags(m));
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
  // The box of cells that hold anything (blocks or observed space): the rest stays unknown, and
  // a 400 x 400 map of an 8 x 6 m room is mostly the rest.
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
  int y_lo = kmax >= 0 ? static_cast<int>(kmin / W) : H, y_hi = kmax >= 0 ? static_cast<int>(kmax / W) : -1;
  int x_lo = W, x_hi = -1;
  for (size_t b = 0; b < nb; ++b) {  // columns of the blocks (rows came from kmin/kmax)
    const int64_t ci = static_cast<int64_t>(m.cell_i[b]) - m.min_i;
    if (ci >= 0 && ci < W) {
      x_lo = std::min(x_lo, static_cast<int>(ci));
      x_hi = std::max(x_hi, static_cast<int>(ci));
    }
  }
  if (have_observed) {
    for (int y = 0; y < H; ++y) {
      const float* row = m.observed_z_min.data() + static_cast<int64_t>(y) * W;
      bool any = false;
      for (int x = 0; x < W; ++x) any |= row[x] == row[x];  // vectorisable: no early exit
      if (!any) continue;
      y_lo = std::min(y_lo, y);
      y_hi = std::max(y_hi, y);
      int a = 0, b = W - 1;
      while (!(row[a] == row[a])) ++a;
      while (!(row[b] == row[b])) --b;
      x_lo = std::min(x_lo, a);
      x_hi = std::max(x_hi, b);
    }
  }
  const float* fz = g.floor_z.data();
  std::vector<float> nan_row(static_cast<size_t>(W) + 2, kNaN);
  int8_t* cls = g.classes.data();  // a local pointer: int8 stores would alias g.classes' own
  // Counted in registers as we go (a histogram in memory is a store-to-load chain).
  int64_t n_free = 0, n_obstacle = 0, n_negative = 0;
  for (int y = y_lo; y <= y_hi; ++y) {
    const float* row = fz + static_cast<int64_t>(y) * W;
    const float* up = y + 1 < H ? row + W : nan_row.data();
    const float* down = y > 0 ? row - W : nan_row.data();
    const float* seen = have_observed ? m.observed_z_min.data() + static_cast<int64_t>(y) * W : nan_row.data();
    int8_t* out = cls + static_cast<int64_t>(y) * W;
    for (int x = x_lo; x <= x_hi; ++x) {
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
      const int8_t on_floor = (s < deep) | drop_inside | edge ? kNegative
                                                              : (c0 == kUntraversableMark ? kObstacle : kFree);
      // No support: a beam below the floor is a hole; one down to the floor band without a hit
      // is a grazing floor between scan lines; otherwise the floor was not seen.
      const int8_t no_floor = lo < deep ? kNegative : (lo <= support_max ? kGrazingMark : kUnknown);
      out[x] = c0 == kObstacle ? int8_t{kObstacle} : (s == s ? on_floor : no_floor);
    }
  }
  if (y_lo <= y_hi && x_lo <= x_hi) close_scan_gaps(g, p, support_max, deep, x_lo, x_hi, y_lo, y_hi);
  for (int y = y_lo; y <= y_hi; ++y) {
    const int8_t* out = cls + static_cast<int64_t>(y) * W;
    for (int x = x_lo; x <= x_hi; ++x) {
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

}  // namespace tiltmap::projection2d
