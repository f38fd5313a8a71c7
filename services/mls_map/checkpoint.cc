#include "checkpoint.h"

#include <fcntl.h>
#include <unistd.h>
#include <zlib.h>

#include <algorithm>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>

#include "tiltmap/snapshot.h"
#include "tiltmap/zlib_codec.h"

namespace tiltmap::mls {
namespace fs = std::filesystem;
namespace {

const char kMagic[8] = {'T', 'M', 'L', 'S', 'C', 'K', 'P', 'T'};

template <class T>
void put(std::vector<uint8_t>& out, size_t at, T v) {
  for (size_t k = 0; k < sizeof(T); ++k) out[at + k] = static_cast<uint8_t>(static_cast<uint64_t>(v) >> (8 * k));
}
template <class T>
T get(const uint8_t* p) {
  uint64_t v = 0;
  for (size_t k = 0; k < sizeof(T); ++k) v |= static_cast<uint64_t>(p[k]) << (8 * k);
  return static_cast<T>(v);
}

}  // namespace

bool looks_like_checkpoint(const uint8_t* data, size_t n) {
  return n >= sizeof(kMagic) && std::memcmp(data, kMagic, sizeof(kMagic)) == 0;
}

std::vector<uint8_t> encode_checkpoint(const tiltmap_lcm::mls_block_list_t& body, const CheckpointMeta& meta) {
  const int size = body.getEncodedSize();
  std::vector<uint8_t> raw(static_cast<size_t>(size));
  if (body.encode(raw.data(), 0, size) != size) throw CheckpointError("checkpoint: encoding failed");
  std::vector<uint8_t> payload = zlib_compress(raw.data(), raw.size());
  std::vector<uint8_t> out(kCheckpointHeaderBytes + payload.size());
  std::memcpy(out.data(), kMagic, 8);
  put<uint32_t>(out, 8, kCheckpointVersion);
  put<uint32_t>(out, 12, static_cast<uint32_t>(kCheckpointHeaderBytes));
  put<uint64_t>(out, 16, payload.size());
  put<uint32_t>(out, 24, static_cast<uint32_t>(crc32(0L, payload.data(), static_cast<uInt>(payload.size()))));
  put<uint32_t>(out, 28, static_cast<uint32_t>(raw.size()));
  put<int64_t>(out, 32, meta.points_inserted);
  put<int64_t>(out, 40, meta.sweep_id);
  std::memcpy(out.data() + kCheckpointHeaderBytes, payload.data(), payload.size());
  return out;
}

tiltmap_lcm::mls_block_list_t decode_checkpoint(const uint8_t* data, size_t n, CheckpointMeta& meta) {
  if (n < kCheckpointHeaderBytes)
    throw CheckpointError("truncated: " + std::to_string(n) + " bytes, shorter than the header");
  if (std::memcmp(data, kMagic, 8) != 0) throw CheckpointError("not a tiltmap MLS checkpoint (bad magic)");
  const uint32_t version = get<uint32_t>(data + 8);
  if (version != kCheckpointVersion) throw CheckpointError("unsupported version " + std::to_string(version));
  const uint32_t header = get<uint32_t>(data + 12);
  if (header != kCheckpointHeaderBytes) throw CheckpointError("bad header size " + std::to_string(header));
  const uint64_t length = get<uint64_t>(data + 16);
  if (length != n - kCheckpointHeaderBytes)
    throw CheckpointError("truncated or padded: header says " + std::to_string(length) + " payload bytes, file has " +
                          std::to_string(n - kCheckpointHeaderBytes));
  const uint32_t crc = get<uint32_t>(data + 24);
  const uint8_t* payload = data + kCheckpointHeaderBytes;
  if (static_cast<uint32_t>(crc32(0L, payload, static_cast<uInt>(length))) != crc)
    throw CheckpointError("CRC mismatch (corrupt file)");
  const uint32_t raw_bytes = get<uint32_t>(data + 28);
  meta.points_inserted = get<int64_t>(data + 32);
  meta.sweep_id = get<int64_t>(data + 40);
  std::vector<uint8_t> raw;
  try {
    raw = zlib_decompress(payload, length, kMaxSnapshotBodyBytes);
  } catch (const std::exception& e) {
    throw CheckpointError(std::string("payload does not inflate: ") + e.what());
  }
  if (raw.size() != raw_bytes) throw CheckpointError("inflated size disagrees with the header");
  tiltmap_lcm::mls_block_list_t body;
  if (body.decode(raw.data(), 0, static_cast<int>(raw.size())) != static_cast<int>(raw.size()))
    throw CheckpointError("body does not decode as mls_block_list_t");
  return body;
}

tiltmap_lcm::mls_block_list_t read_checkpoint(const std::string& path, CheckpointMeta& meta) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw CheckpointError("cannot open " + path);
  std::vector<uint8_t> bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  return decode_checkpoint(bytes.data(), bytes.size(), meta);
}

CheckpointDir::CheckpointDir(std::string dir, int keep) : dir_(std::move(dir)), keep_(std::max(1, keep)) {
  std::error_code ec;
  fs::create_directories(dir_, ec);
  if (ec) throw CheckpointError("cannot create checkpoint directory " + dir_ + ": " + ec.message());
}

std::vector<std::pair<int64_t, std::string>> CheckpointDir::list() const {
  std::vector<std::pair<int64_t, std::string>> out;
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(dir_, ec)) {
    const std::string name = e.path().filename().string();
    if (name.rfind("checkpoint-", 0) != 0 || e.path().extension() != ".mlsck") continue;
    const std::string digits = name.substr(11, name.size() - 11 - 6);
    if (digits.empty() || digits.find_first_not_of("0123456789") != std::string::npos) continue;
    out.emplace_back(std::stoll(digits), e.path().string());
  }
  std::sort(out.begin(), out.end());
  return out;
}

std::string CheckpointDir::write(const tiltmap_lcm::mls_block_list_t& body, const CheckpointMeta& meta) {
  auto files = list();
  const int64_t seq = files.empty() ? 1 : files.back().first + 1;
  char name[64];
  std::snprintf(name, sizeof name, "checkpoint-%09lld.mlsck", static_cast<long long>(seq));
  const std::string path = (fs::path(dir_) / name).string();
  write_file_atomically(path, encode_checkpoint(body, meta));
  files.emplace_back(seq, path);
  for (size_t k = 0; k + static_cast<size_t>(keep_) < files.size(); ++k) {
    std::error_code ec;
    fs::remove(files[k].second, ec);
  }
  return path;
}

bool CheckpointDir::restore_latest(tiltmap_lcm::mls_block_list_t& body, CheckpointMeta& meta, std::string& path,
                                   std::vector<std::string>& refused) const {
  auto files = list();
  for (auto it = files.rbegin(); it != files.rend(); ++it) {
    try {
      body = read_checkpoint(it->second, meta);
      path = it->second;
      return true;
    } catch (const std::exception& e) {
      refused.push_back(it->second + ": " + e.what());
    }
  }
  return false;
}

}  // namespace tiltmap::mls
