// Files that survive a crash at any instant: the old content or the new one, never half of each.
#pragma once
#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

namespace tiltmap {

struct AtomicFileError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

// Writes `bytes` to `path` atomically: path.tmp, fsync, rename, fsync of the directory.
// Throws AtomicFileError naming the step that failed (the temp file is removed).
void write_file_atomically(const std::string& path, const std::vector<uint8_t>& bytes);

}  // namespace tiltmap
