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
  constexpr int8_t kUntraversableMark = 4;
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
      const int8_t on_floor = s < deep ? kNegative : (c0 == kUntraversableMark ? kObstacle : (edge ? kNegative : kFree));
      // No support: a beam below the floor is a hole; one down to the floor band without a hit
      // is a grazing floor between scan lines; otherwise the floor was not seen.
      const float lo = seen[x];
      const int8_t no_floor = lo < deep ? kNegative : (lo <= support_max ? kFree : kUnknown);
      const int8_t c = c0 == kObstacle ? kObstacle : (s == s ? on_floor : no_floor);
      out[x] = c;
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
