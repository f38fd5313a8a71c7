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
    if (seq <= last || seq - last - 1 > kRestart) return 0;
    return seq - last - 1;
  }

 private:
  std::unordered_map<std::string, int64_t> last_;
};

}  // namespace tiltmap
