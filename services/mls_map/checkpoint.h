// Checkpoint files: the map on disk, so it is never lost.  One file per checkpoint in
// the server's own directory, `checkpoint-<seq>.mlsck`, written atomically (temp file, fsync,
// rename, fsync of the directory); the newest two are kept.
//
// Format (little-endian), shared with tools/tiltmap/mls_io.py:
//   0  char[8]  magic "TMLSCKPT"
//   8  uint32   version (1)
//  12  uint32   header bytes (48)
//  16  uint64   payload bytes
//  24  uint32   CRC-32 (zlib) of the payload
//  28  uint32   raw bytes (the encoded mls_block_list_t before compression)
//  32  int64    points inserted
//  40  int64    sweep id of the last sweep in the map (-1 none)
//  48  payload  zlib(mls_block_list_t encoded)
#pragma once
#include <cstdint>
#include <stdexcept>
#include <string>
#include <tiltmap_lcm/mls_block_list_t.hpp>
#include <vector>

#include "tiltmap/atomic_file.h"

namespace tiltmap::mls {

struct CheckpointError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

struct CheckpointMeta {
  int64_t points_inserted = 0;
  int64_t sweep_id = -1;
};

constexpr uint32_t kCheckpointVersion = 1;
constexpr size_t kCheckpointHeaderBytes = 48;

std::vector<uint8_t> encode_checkpoint(const tiltmap_lcm::mls_block_list_t& body, const CheckpointMeta& meta);
// Whether the bytes start with a checkpoint's magic (what a reader of several file kinds asks).
bool looks_like_checkpoint(const uint8_t* data, size_t n);
// Throws CheckpointError naming what is wrong (magic, version, truncated, CRC, body).
tiltmap_lcm::mls_block_list_t decode_checkpoint(const uint8_t* data, size_t n, CheckpointMeta& meta);

using tiltmap::write_file_atomically;  // tiltmap/atomic_file.h (throws AtomicFileError)
tiltmap_lcm::mls_block_list_t read_checkpoint(const std::string& path, CheckpointMeta& meta);

class CheckpointDir {
 public:
  explicit CheckpointDir(std::string dir, int keep = 2);
  // Writes the next checkpoint; returns its path.  Removes all but the newest `keep`.
  std::string write(const tiltmap_lcm::mls_block_list_t& body, const CheckpointMeta& meta);
  // The newest valid checkpoint (false if none).  Every refused file is reported in `refused`
  // ("path: reason"), and left on disk.
  bool restore_latest(tiltmap_lcm::mls_block_list_t& body, CheckpointMeta& meta, std::string& path,
                      std::vector<std::string>& refused) const;
  // Existing checkpoint files, oldest first.
  std::vector<std::pair<int64_t, std::string>> list() const;
  const std::string& dir() const { return dir_; }

 private:
  std::string dir_;
  int keep_;
};

}  // namespace tiltmap::mls
