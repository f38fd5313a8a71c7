#include "snapshot_decoder.h"

#include <zlib.h>

#include <cmath>
#include <string>

#include "tiltmap/snapshot.h"

namespace tiltmap::projection2d {
namespace {

// Inflates `n` bytes into exactly out.size() bytes; false when the stream is not exactly that
// long or is corrupt (the caller then takes the common decoder, which says which).
bool inflate_exact(const uint8_t* data, size_t n, std::vector<uint8_t>& out) {
  z_stream zs{};
  if (inflateInit(&zs) != Z_OK) return false;
  zs.next_in = const_cast<Bytef*>(data);
  zs.avail_in = static_cast<uInt>(n);
  zs.next_out = out.data();
  zs.avail_out = static_cast<uInt>(out.size());
  const int rc = inflate(&zs, Z_FINISH);
  const bool ok = rc == Z_STREAM_END && zs.total_out == out.size();
  inflateEnd(&zs);
  return ok;
}

}  // namespace

const tiltmap_lcm::mls_block_list_t& SnapshotDecoder::decode(const tiltmap_lcm::mls_snapshot_t& s) {
  tiltmap_lcm::mls_block_list_t& body = bodies_[1 - current_];
  // zlib cannot expand a byte into more than about 1032, so a larger raw_bytes is a lie.
  const bool hint = s.encoding == tiltmap_lcm::mls_snapshot_t::ZLIB && s.nbytes > 0 &&
                    s.nbytes == static_cast<int32_t>(s.payload.size()) && s.raw_bytes > 0 &&
                    static_cast<size_t>(s.raw_bytes) <= kMaxSnapshotBodyBytes &&
                    static_cast<int64_t>(s.raw_bytes) <= 1100 * static_cast<int64_t>(s.nbytes) + 64;
  raw_.resize(hint ? static_cast<size_t>(s.raw_bytes) : 0);
  if (hint && inflate_exact(s.payload.data(), s.payload.size(), raw_)) {
    int used = -1;
    try {
      used = body.decode(raw_.data(), 0, static_cast<int>(raw_.size()));
    } catch (const std::exception& e) {
      throw SnapshotError(std::string("snapshot: body does not decode: ") + e.what());
    }
    if (used < 0) throw SnapshotError("snapshot: body does not decode as mls_block_list_t");
    tiltmap::check_snapshot_body(body);
  } else {
    ++slow_path_;
    body = tiltmap::decode_snapshot(s);
  }
  current_ = 1 - current_;
  return bodies_[current_];
}

}  // namespace tiltmap::projection2d
