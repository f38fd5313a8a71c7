// zlib for big messages (docs/design.md §2: snapshots and grids are compressed to fit UDP datagrams).
#pragma once
#include <cstdint>
#include <stdexcept>
#include <vector>

namespace tiltmap {

std::vector<uint8_t> zlib_compress(const uint8_t* data, size_t n, int level = 6);
// Throws std::runtime_error on corrupt input or when the output would exceed max_bytes
// (a hostile message cannot make us allocate without bound).
std::vector<uint8_t> zlib_decompress(const uint8_t* data, size_t n, size_t max_bytes);

}  // namespace tiltmap
