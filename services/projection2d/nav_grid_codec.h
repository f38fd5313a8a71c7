// NAV_GRID on the wire (lcmtypes/nav_grid_t.lcm): the class raster as an MRPT
// COccupancyGridMap2D (free 1, obstacle and negative obstacle 0, unknown 0.5), serialized with
// MRPT's own archive so any MRPT program reads it as it is, plus the int8 raster; both zlib'd
// (level 1, run-length strategy: the rasters are long runs of one class, and this is ten times
// faster than level 9 for a grid half the size of level 1's default strategy), and the grid's status.
#pragma once
#include <mrpt/maps/COccupancyGridMap2D.h>

#include <cstdint>
#include <stdexcept>
#include <tiltmap_lcm/nav_grid_t.hpp>
#include <vector>

#include "projection.h"

namespace tiltmap::projection2d {

struct NavGridError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

// Largest blob a receiver inflates (16 M cells of 1 byte, MRPT's header on top).
constexpr size_t kMaxGridBlobBytes = (16u << 20) + 4096;

// The occupancy value MRPT reads for a class (its getCell() convention: 1 free, 0 occupied).
float occupancy_of(int8_t cell_class);

mrpt::maps::COccupancyGridMap2D to_occupancy_grid(const NavGrid& grid);
std::vector<uint8_t> serialize_grid(const mrpt::maps::COccupancyGridMap2D& grid);
// Throws NavGridError when the bytes are not a serialized COccupancyGridMap2D.
mrpt::maps::COccupancyGridMap2D deserialize_grid(const uint8_t* data, size_t n);

// zlib (RFC 1950) of the bytes, level 1 with the run-length strategy.
std::vector<uint8_t> deflate_runs(const uint8_t* data, size_t n);

// Builds NAV_GRID messages, keeping MRPT's grid between grids of the same geometry (it is
// resized and refilled, not rebuilt).  `params` gives the robot size, step height and slope;
// the pose fields come from params (NaN without a pose) and the status from the grid.
class NavGridEncoder {
 public:
  void encode(const NavGrid& grid, const ProjectionParams& params, int64_t snapshot_seq, int64_t utime, bool compress,
              tiltmap_lcm::nav_grid_t& out);

 private:
  mrpt::maps::COccupancyGridMap2D map_;
  int width_ = -1, height_ = -1;
  double x_min_ = 0, y_min_ = 0, resolution_ = 0;
};

tiltmap_lcm::nav_grid_t make_nav_grid_message(const NavGrid& grid, const ProjectionParams& params, int64_t snapshot_seq,
                                              int64_t utime, bool compress = true);

// Both blobs of a message, inflated and checked against its geometry (throws NavGridError).  A
// message without MRPT's grid (n_mrpt_bytes = 0: a projection stage that sends only the class
// raster, such as the Python example) gets one made from its classes, as projection2d makes it.
struct DecodedNavGrid {
  NavGrid grid;  // classes, geometry and status (floor_z empty)
  mrpt::maps::COccupancyGridMap2D occupancy;
  bool occupancy_from_classes = false;  // the message carried no MRPT grid
};
DecodedNavGrid decode_nav_grid_message(const tiltmap_lcm::nav_grid_t& msg);

}  // namespace tiltmap::projection2d
