// Gaps in the sequence numbers of a message stream: the messages that never came.  The bus is
// UDP, so a message can be lost before it reaches a process (the kernel drops what a socket's
// buffer cannot hold while the process does not run), and nothing else would tell.
//
//   SeqGaps gaps;
//   if (int64_t lost = gaps.note(cloud.source, cloud.scan_seq)) hb.count("scans_seq_gaps", lost);
#pragma once
#include <cstdint>
#include <string>
#include <unordered_map>

namespace tiltmap {

class SeqGaps {
 public:
  // A jump forward by more than this, or any step back, is the source starting again.
  static constexpr int64_t kRestart = 100000;
  static constexpr size_t kMaxSources = 64;  // a stream of made-up source names stays bounded

  // How many numbers of `source`'s stream were skipped before `seq` (0 for its first message).
  int64_t note(const std::string& source, int64_t seq) {
    auto it = last_.find(source);
    if (it == last_.end()) {
      if (last_.size() >= kMaxSources) last_.clear();
      last_.emplace(source, seq);
      return 0;
    }
    const int64_t last = it->second;
    it->second = seq;
    if (seq <= last) return 0;
    // In unsigned arithmetic: a hostile stream can send any int64, and seq - last can overflow.
    const uint64_t gap = static_cast<uint64_t>(seq) - static_cast<uint64_t>(last) - 1;
    return gap > static_cast<uint64_t>(kRestart) ? 0 : static_cast<int64_t>(gap);
  }

 private:
  std::unordered_map<std::string, int64_t> last_;
};

}  // namespace tiltmap
