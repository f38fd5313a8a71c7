// What the planes process reads and writes: block lists from snapshots, checkpoints, blocks.csv
// and lcm logs; plane_list_t messages; planes.json (docs/design.md §8); options from the TOML (docs/design.md §7).
#pragma once
#include <cstdint>
#include <stdexcept>
#include <string>
#include <tiltmap_lcm/mls_block_list_t.hpp>
#include <tiltmap_lcm/plane_list_t.hpp>
#include <vector>

#include "plane_detector.h"
#include "tiltmap/config.h"

namespace tiltmap::planes {

struct InputError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

// planes.max_angle (deg), planes.epsilon (mm), planes.probability, planes.radius (cells),
// planes.cell_size (mm; the snapshot's own cell size wins when it has one), ...
PlaneOptions options_from_config(const Config& config);

// Blocks of a decoded body.  Blocks with a non-finite coordinate or a negative height are kept in
// place (so indices still match the snapshot) but marked unusable; `bad` counts them.
std::vector<Block> blocks_from_list(const tiltmap_lcm::mls_block_list_t& body, int64_t* bad = nullptr);

// One map to process, from a file: an lcm log (the `index`-th MLS_SNAPSHOT on `channel`, -1 = the
// last), an encoded mls_snapshot_t, an encoded mls_block_list_t (raw or zlib: a checkpoint body),
// or a blocks.csv (docs/design.md §8).  Throws InputError with the reason.
struct MapInput {
  tiltmap_lcm::mls_block_list_t body;
  int64_t snapshot_seq = -1, snapshot_utime = 0;
  std::string source;  // "log", "snapshot", "block_list", "csv"
};
MapInput read_map_file(const std::string& path, const std::string& channel = "MLS_SNAPSHOT", int index = -1);

tiltmap_lcm::plane_list_t to_plane_list(const PlaneResult& result, int32_t nblocks);

// planes.json: [{"id", "point", "normal", "inliers" (block indices), "rms", "label", "extent"}].
std::string planes_json(const tiltmap_lcm::plane_list_t& planes);

}  // namespace tiltmap::planes
