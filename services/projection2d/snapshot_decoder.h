// MLS_SNAPSHOT bodies decoded for projection2d without reallocating: the body is inflated
// straight into a buffer kept between snapshots, sized by the envelope's raw_bytes, and decoded
// into one of two block lists kept too (their arrays keep their capacity); the other one still
// holds the last good body, so a refused snapshot leaves it in place.  The checks are those of
// tiltmap::decode_snapshot (services/common/snapshot.cc), which is used as it is whenever
// raw_bytes cannot be trusted as the exact size (0, too large for the payload, or wrong).
#pragma once
#include <cstdint>
#include <tiltmap_lcm/mls_block_list_t.hpp>
#include <tiltmap_lcm/mls_snapshot_t.hpp>
#include <vector>

namespace tiltmap::projection2d {

class SnapshotDecoder {
 public:
  // The decoded body, which becomes body(); throws tiltmap::SnapshotError as decode_snapshot does,
  // and body() is then still the last body decoded.
  const tiltmap_lcm::mls_block_list_t& decode(const tiltmap_lcm::mls_snapshot_t& snapshot);
  const tiltmap_lcm::mls_block_list_t& body() const { return bodies_[current_]; }
  // How many snapshots took the common decoder because raw_bytes was not the body's size.
  int64_t slow_path() const { return slow_path_; }

 private:
  std::vector<uint8_t> raw_;
  tiltmap_lcm::mls_block_list_t bodies_[2];
  int current_ = 0;
  int64_t slow_path_ = 0;
};

}  // namespace tiltmap::projection2d
