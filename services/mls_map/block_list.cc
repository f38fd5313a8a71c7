#include "block_list.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>

#include "ray_traversal.h"

namespace tiltmap::mls {
namespace {

tiltmap_lcm::mls_block_list_t empty_list(const MlsGrid& grid) {
  tiltmap_lcm::mls_block_list_t out;
  out.cell_size_m = grid.options().cell_size_m;
  out.origin_x_m = grid.options().origin_x_m;
  out.origin_y_m = grid.options().origin_y_m;
  out.min_i = out.min_j = out.ni = out.nj = out.nblocks = out.ncells = 0;
  return out;
}

void push_block(tiltmap_lcm::mls_block_list_t& out, const MlsGrid& grid, int64_t i, int64_t j, const Block& b) {
  out.cell_i.push_back(static_cast<int32_t>(i));
  out.cell_j.push_back(static_cast<int32_t>(j));
  out.x.push_back(b.x);
  out.y.push_back(b.y);
  out.z.push_back(b.export_z());
  out.variance.push_back(b.variance);
  out.height.push_back(b.height());
  out.hits.push_back(static_cast<int32_t>(b.hits()));
  out.kind.push_back(static_cast<int8_t>(b.kind()));
  out.flags.push_back(grid.traversable(i, j, b) ? tiltmap_lcm::mls_block_list_t::TRAVERSABLE : 0);
}

void finish(tiltmap_lcm::mls_block_list_t& out) {
  out.nblocks = static_cast<int32_t>(out.cell_i.size());
  out.ncells = static_cast<int32_t>(out.observed_z_min.size());
}

void set_region(tiltmap_lcm::mls_block_list_t& out, const CellRegion& r) {
  out.min_i = static_cast<int32_t>(r.i0);
  out.min_j = static_cast<int32_t>(r.j0);
  out.ni = static_cast<int32_t>(r.i1 - r.i0 + 1);
  out.nj = static_cast<int32_t>(r.j1 - r.j0 + 1);
}

void push_observed(tiltmap_lcm::mls_block_list_t& out, const Cell* c) {
  const float nan = std::numeric_limits<float>::quiet_NaN();
  if (c && c->observed()) {
    out.observed_z_min.push_back(static_cast<float>(c->observed_lo_mm) / 1000.0f);
    out.observed_z_max.push_back(static_cast<float>(c->observed_hi_mm) / 1000.0f);
  } else {
    out.observed_z_min.push_back(nan);
    out.observed_z_max.push_back(nan);
  }
}

}  // namespace

bool full_region(const MlsGrid& grid, CellRegion& r) { return grid.touched_range(r.i0, r.j0, r.i1, r.j1); }

bool world_region(const MlsGrid& grid, double min_x, double min_y, double max_x, double max_y, CellRegion& r) {
  CellRegion all;
  if (!full_region(grid, all)) return false;
  if (!(std::isfinite(min_x) && std::isfinite(min_y) && std::isfinite(max_x) && std::isfinite(max_y))) return false;
  if (max_x < min_x || max_y < min_y) return false;
  // Clamp in double before converting, so a huge request cannot overflow the cell index.
  const double lim = 1e9;
  r.i0 = std::max(all.i0, grid.cell_i(std::clamp(min_x, -lim, lim)));
  r.j0 = std::max(all.j0, grid.cell_j(std::clamp(min_y, -lim, lim)));
  r.i1 = std::min(all.i1, grid.cell_i(std::clamp(max_x, -lim, lim)));
  r.j1 = std::min(all.j1, grid.cell_j(std::clamp(max_y, -lim, lim)));
  return r.i0 <= r.i1 && r.j0 <= r.j1;
}

tiltmap_lcm::mls_block_list_t to_block_list(const MlsGrid& grid, const CellRegion* region, bool with_observed) {
  auto out = empty_list(grid);
  CellRegion r;
  if (region)
    r = *region;
  else if (!full_region(grid, r))
    return out;
  set_region(out, r);
  const size_t ncells = static_cast<size_t>(out.ni) * static_cast<size_t>(out.nj);
  out.cell_i.reserve(grid.block_count());
  if (with_observed) {
    out.observed_z_min.reserve(ncells);
    out.observed_z_max.reserve(ncells);
  }
  for (int64_t j = r.j0; j <= r.j1; ++j) {
    for (int64_t i = r.i0; i <= r.i1; ++i) {
      const Cell* c = grid.cell(i, j);
      if (with_observed) push_observed(out, c);
      if (!c) continue;
      for (int32_t k = c->head; k != kNone; k = grid.block(k).next) push_block(out, grid, i, j, grid.block(k));
    }
  }
  finish(out);
  return out;
}

tiltmap_lcm::mls_block_list_t horizontal_section(const MlsGrid& grid, double z, double tolerance) {
  auto out = empty_list(grid);
  CellRegion r;
  if (!full_region(grid, r)) return out;
  set_region(out, r);
  if (!(tolerance > 0)) tolerance = grid.options().cell_size_m / 2;
  for (int64_t j = r.j0; j <= r.j1; ++j) {
    for (int64_t i = r.i0; i <= r.i1; ++i) {
      const Cell* c = grid.cell(i, j);
      if (!c) continue;
      for (int32_t k = c->head; k != kNone; k = grid.block(k).next) {
        const Block& b = grid.block(k);
        if (b.distance(static_cast<float>(z)) <= tolerance) push_block(out, grid, i, j, b);
      }
    }
  }
  finish(out);
  return out;
}

tiltmap_lcm::mls_block_list_t vertical_section(const MlsGrid& grid, double x0, double y0, double x1, double y1) {
  auto out = empty_list(grid);
  CellRegion all;
  if (!full_region(grid, all)) return out;
  const auto& o = grid.options();
  const double inv = 1.0 / o.cell_size_m;
  // Clip the segment to the touched range so a hostile segment cannot walk a billion cells.
  auto clampx = [&](double x) {
    return std::clamp(x, o.origin_x_m + all.i0 * o.cell_size_m, o.origin_x_m + (all.i1 + 1) * o.cell_size_m - 1e-6);
  };
  auto clampy = [&](double y) {
    return std::clamp(y, o.origin_y_m + all.j0 * o.cell_size_m, o.origin_y_m + (all.j1 + 1) * o.cell_size_m - 1e-6);
  };
  x0 = clampx(x0);
  x1 = clampx(x1);
  y0 = clampy(y0);
  y1 = clampy(y1);
  CellRegion r{std::min(grid.cell_i(x0), grid.cell_i(x1)), std::min(grid.cell_j(y0), grid.cell_j(y1)),
               std::max(grid.cell_i(x0), grid.cell_i(x1)), std::max(grid.cell_j(y0), grid.cell_j(y1))};
  set_region(out, r);
  traverse_cells((x0 - o.origin_x_m) * inv, (y0 - o.origin_y_m) * inv, (x1 - o.origin_x_m) * inv,
                 (y1 - o.origin_y_m) * inv, [&](int64_t i, int64_t j, double, double) {
                   const Cell* c = grid.cell(i, j);
                   if (c)
                     for (int32_t k = c->head; k != kNone; k = grid.block(k).next)
                       push_block(out, grid, i, j, grid.block(k));
                   return true;
                 });
  finish(out);
  return out;
}

tiltmap_lcm::mls_block_list_t observed_bands(const MlsGrid& grid, const CellRegion& r) {
  auto out = empty_list(grid);
  set_region(out, r);
  for (int64_t j = r.j0; j <= r.j1; ++j)
    for (int64_t i = r.i0; i <= r.i1; ++i) push_observed(out, grid.cell(i, j));
  finish(out);
  return out;
}

void load_block_list(const tiltmap_lcm::mls_block_list_t& l, MlsGrid& grid) {
  const auto& o = grid.options();
  const size_t n = static_cast<size_t>(std::max(0, l.nblocks));
  if (l.nblocks < 0 || l.ncells < 0 || l.ni < 0 || l.nj < 0) throw BlockListError("negative count");
  if (l.cell_i.size() != n || l.cell_j.size() != n || l.x.size() != n || l.y.size() != n || l.z.size() != n ||
      l.variance.size() != n || l.height.size() != n || l.hits.size() != n || l.kind.size() != n || l.flags.size() != n)
    throw BlockListError("block arrays disagree with nblocks");
  if (std::fabs(l.cell_size_m - o.cell_size_m) > 1e-9)
    throw BlockListError("cell size " + std::to_string(l.cell_size_m) + " m differs from the server's " +
                         std::to_string(o.cell_size_m) + " m");
  if (std::fabs(l.origin_x_m - o.origin_x_m) > 1e-6 || std::fabs(l.origin_y_m - o.origin_y_m) > 1e-6)
    throw BlockListError("grid origin differs from the server's");
  if (l.ncells != 0 && static_cast<int64_t>(l.ncells) != static_cast<int64_t>(l.ni) * l.nj)
    throw BlockListError("ncells != ni * nj");
  if (l.observed_z_min.size() != static_cast<size_t>(l.ncells) ||
      l.observed_z_max.size() != static_cast<size_t>(l.ncells))
    throw BlockListError("observed arrays disagree with ncells");
  if (l.ncells && (!grid.in_bounds(l.min_i, l.min_j) ||
                   !grid.in_bounds(static_cast<int64_t>(l.min_i) + l.ni - 1, static_cast<int64_t>(l.min_j) + l.nj - 1)))
    throw BlockListError("region outside the grid's bounds");
  const double zmax = o.max_abs_z_m;
  for (size_t k = 0; k < n; ++k) {
    if (!grid.in_bounds(l.cell_i[k], l.cell_j[k]))
      throw BlockListError("block " + std::to_string(k) + " outside the grid's bounds");
    if (!(std::isfinite(l.x[k]) && std::isfinite(l.y[k]) && std::isfinite(l.z[k]) && std::fabs(l.z[k]) <= zmax &&
          std::isfinite(l.height[k]) && l.height[k] >= 0 && l.height[k] <= 2 * zmax && std::isfinite(l.variance[k]) &&
          l.variance[k] > 0 && l.hits[k] >= 0))
      throw BlockListError("block " + std::to_string(k) + " has a non-finite or impossible value");
    if (l.kind[k] != kHorizontal && l.kind[k] != kVertical)
      throw BlockListError("block " + std::to_string(k) + " has an unknown kind");
    if (k > 0 && (l.cell_j[k] < l.cell_j[k - 1] || (l.cell_j[k] == l.cell_j[k - 1] && l.cell_i[k] < l.cell_i[k - 1])))
      throw BlockListError("blocks are not in cell order");
  }
  for (int32_t k = 0; k < l.ncells; ++k) {
    float lo = l.observed_z_min[static_cast<size_t>(k)], hi = l.observed_z_max[static_cast<size_t>(k)];
    if (std::isnan(lo) != std::isnan(hi) ||
        (!std::isnan(lo) && !(std::fabs(lo) <= 32.7f && std::fabs(hi) <= 32.7f && lo <= hi)))
      throw BlockListError("observed band " + std::to_string(k) + " is inconsistent");
  }
  grid.clear();
  for (size_t k = 0; k < n; ++k) {
    Block b{};
    b.x = l.x[k];
    b.y = l.y[k];
    b.variance = l.variance[k];
    const Kind kind = l.kind[k] == kVertical ? kVertical : kHorizontal;
    if (kind == kVertical) {
      b.top = l.z[k];
      b.bottom = l.z[k] - l.height[k];
      b.z = 0.5f * (b.top + b.bottom);  // the mean of a vertical block is not on the wire
    } else {
      b.z = b.top = b.bottom = l.z[k];
    }
    b.set(static_cast<uint32_t>(std::min<int32_t>(l.hits[k], 1 << 30)), kind);
    grid.append_block(l.cell_i[k], l.cell_j[k], b);
  }
  for (int32_t k = 0; k < l.ncells; ++k) {
    float lo = l.observed_z_min[static_cast<size_t>(k)], hi = l.observed_z_max[static_cast<size_t>(k)];
    if (std::isnan(lo)) continue;
    int64_t i = l.min_i + k % l.ni, j = l.min_j + k / l.ni;
    grid.set_observed_mm(i, j, static_cast<int16_t>(std::lround(lo * 1000.0f)),
                         static_cast<int16_t>(std::lround(hi * 1000.0f)));
  }
}

}  // namespace tiltmap::mls
