// MLS snapshots on the wire: mls_snapshot_t.payload = zlib(mls_block_list_t), docs/design.md §2, §5.
// One encoder and one validating decoder for the map server and every consumer.
#pragma once
#include <stdexcept>
#include <string>
#include <tiltmap_lcm/mls_block_list_t.hpp>
#include <tiltmap_lcm/mls_snapshot_t.hpp>

namespace tiltmap {

struct SnapshotError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

// Largest body a receiver will inflate, and the most cells a region may claim (a hostile message
// cannot make a receiver allocate more).  An office map's body is about 2 MB; 64 MB is a building.
constexpr size_t kMaxSnapshotBodyBytes = 64u << 20;
constexpr int64_t kMaxSnapshotCells = int64_t(1) << 26;

// Fills the envelope's payload, encoding, sizes and nblocks from `body` (the other envelope fields
// are the caller's).
void encode_snapshot(const tiltmap_lcm::mls_block_list_t& body, tiltmap_lcm::mls_snapshot_t& out, bool compress = true);

// Inflates and decodes the body and checks that it does not lie: array sizes agree, counts are
// non-negative, the cell size is positive and finite.  Throws SnapshotError with the reason.
tiltmap_lcm::mls_block_list_t decode_snapshot(const tiltmap_lcm::mls_snapshot_t& snapshot);

// decode_snapshot's checks on a body decoded some other way (a consumer that inflates into its own
// buffers); throws SnapshotError with the reason.
void check_snapshot_body(const tiltmap_lcm::mls_block_list_t& body);

}  // namespace tiltmap
