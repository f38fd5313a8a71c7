// The grid as the wire's column lists (lcmtypes/mls_block_list_t.lcm) and back: snapshots,
// regions, sections, and restoring a map from a checkpoint or an MLS_LOAD.
#pragma once
#include <cstdint>
#include <stdexcept>
#include <tiltmap_lcm/mls_block_list_t.hpp>

#include "mls_grid.h"

namespace tiltmap::mls {

struct BlockListError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

// A rectangle of cells, inclusive.
struct CellRegion {
  int64_t i0, j0, i1, j1;
};

// The touched part of the map (false when empty).
bool full_region(const MlsGrid& grid, CellRegion& region);
// The cells meeting the world rectangle, clipped to the touched part (false when empty).
bool world_region(const MlsGrid& grid, double min_x, double min_y, double max_x, double max_y, CellRegion& region);

// Every block of the region, cells row-major (j then i), blocks lowest first, with the observed
// bands of every cell of the region when `with_observed`.
tiltmap_lcm::mls_block_list_t to_block_list(const MlsGrid& grid, const CellRegion* region, bool with_observed = true);
// Blocks whose span meets the plane z (± tolerance), over the whole map.
tiltmap_lcm::mls_block_list_t horizontal_section(const MlsGrid& grid, double z, double tolerance);
// Blocks of every cell the segment crosses (in the order crossed), observed bands not sent.
tiltmap_lcm::mls_block_list_t vertical_section(const MlsGrid& grid, double x0, double y0, double x1, double y1);
// The observed bands of the region only (NaN where unexplored).
tiltmap_lcm::mls_block_list_t observed_bands(const MlsGrid& grid, const CellRegion& region);

// Replaces the grid's map with the list (the grid's options stay).  Validates everything: array
// sizes, finite values, the cell size and origin matching the grid's, cells inside the grid's
// bounds, heights >= 0, positive variances.  Throws BlockListError without touching the grid.
void load_block_list(const tiltmap_lcm::mls_block_list_t& list, MlsGrid& grid);

}  // namespace tiltmap::mls
