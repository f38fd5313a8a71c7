// Named counters and the once-a-second heartbeat_t every service publishes (docs/design.md §2).
#pragma once
#include <cstdint>
#include <lcm/lcm-cpp.hpp>
#include <map>
#include <string>

namespace tiltmap {

class Heartbeat {
 public:
  Heartbeat(lcm::LCM& lcm, std::string name, std::string channel = "HEARTBEAT");

  void count(const std::string& counter, int64_t n = 1) { counters_[counter] += n; }
  int64_t counter(const std::string& counter) const;
  const std::map<std::string, int64_t>& counters() const { return counters_; }
  void set_state(const std::string& state) { state_ = state; }
  void set_detail(const std::string& detail) { detail_ = detail; }

  // Publishes when a second has passed since the last one (or `force`).
  void maybe_publish(int64_t now_utime, bool force = false);

 private:
  lcm::LCM& lcm_;
  std::string name_, channel_, state_ = "ready", detail_;
  std::map<std::string, int64_t> counters_;
  int64_t seq_ = 0, last_utime_ = 0;
};

// Host wall clock in microseconds (for heartbeats and logs only, never for data).
int64_t wall_utime();

}  // namespace tiltmap
