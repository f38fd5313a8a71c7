#include "tiltmap/snapshot.h"

#include <cmath>
#include <vector>

#include "tiltmap/zlib_codec.h"

namespace tiltmap {

void encode_snapshot(const tiltmap_lcm::mls_block_list_t& body, tiltmap_lcm::mls_snapshot_t& out, bool compress) {
  int size = body.getEncodedSize();
  std::vector<uint8_t> raw(static_cast<size_t>(size));
  if (body.encode(raw.data(), 0, size) != size) throw SnapshotError("snapshot: encoding failed");
  out.raw_bytes = size;
  out.nblocks = body.nblocks;
  out.cell_size_m = body.cell_size_m;
  if (compress) {
    out.encoding = tiltmap_lcm::mls_snapshot_t::ZLIB;
    out.payload = zlib_compress(raw.data(), raw.size());
  } else {
    out.encoding = tiltmap_lcm::mls_snapshot_t::RAW;
    out.payload = std::move(raw);
  }
  out.nbytes = static_cast<int32_t>(out.payload.size());
}

void check_snapshot_body(const tiltmap_lcm::mls_block_list_t& body) {
  const size_t n = static_cast<size_t>(body.nblocks);
  if (body.nblocks < 0 || body.ni < 0 || body.nj < 0 || body.ncells < 0)
    throw SnapshotError("snapshot: negative count");
  if (!(std::isfinite(body.cell_size_m) && body.cell_size_m > 0))
    throw SnapshotError("snapshot: cell size must be positive");
  if (static_cast<int64_t>(body.ni) * body.nj > kMaxSnapshotCells)
    throw SnapshotError("snapshot: region larger than " + std::to_string(kMaxSnapshotCells) + " cells");
  if (body.ncells != 0 && static_cast<int64_t>(body.ncells) != static_cast<int64_t>(body.ni) * body.nj)
    throw SnapshotError("snapshot: ncells != ni * nj");
  if (body.observed_z_min.size() != static_cast<size_t>(body.ncells) ||
      body.observed_z_max.size() != static_cast<size_t>(body.ncells))
    throw SnapshotError("snapshot: observed arrays disagree with ncells");
  if (body.cell_i.size() != n || body.cell_j.size() != n || body.x.size() != n || body.y.size() != n ||
      body.z.size() != n || body.variance.size() != n || body.height.size() != n || body.hits.size() != n ||
      body.kind.size() != n || body.flags.size() != n)
    throw SnapshotError("snapshot: block arrays disagree with nblocks");
}

tiltmap_lcm::mls_block_list_t decode_snapshot(const tiltmap_lcm::mls_snapshot_t& s) {
  if (s.nbytes != static_cast<int32_t>(s.payload.size()) || s.nbytes <= 0)
    throw SnapshotError("snapshot: payload size disagrees with nbytes");
  std::vector<uint8_t> raw;
  if (s.encoding == tiltmap_lcm::mls_snapshot_t::ZLIB) {
    try {
      raw = zlib_decompress(s.payload.data(), s.payload.size(), kMaxSnapshotBodyBytes);
    } catch (const std::exception& e) {
      throw SnapshotError(std::string("snapshot: ") + e.what());
    }
  } else if (s.encoding == tiltmap_lcm::mls_snapshot_t::RAW) {
    raw = s.payload;
  } else {
    throw SnapshotError("snapshot: unknown encoding " + std::to_string(s.encoding));
  }
  tiltmap_lcm::mls_block_list_t body;
  try {
    if (body.decode(raw.data(), 0, static_cast<int>(raw.size())) < 0)
      throw SnapshotError("snapshot: body does not decode as mls_block_list_t");
  } catch (const SnapshotError&) {
    throw;
  } catch (const std::exception& e) {
    throw SnapshotError(std::string("snapshot: body does not decode: ") + e.what());
  }
  check_snapshot_body(body);
  return body;
}

}  // namespace tiltmap
