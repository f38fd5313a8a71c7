#include "tiltmap/heartbeat.h"

#include <unistd.h>

#include <chrono>
#include <tiltmap_lcm/heartbeat_t.hpp>

namespace tiltmap {

int64_t wall_utime() {
  using namespace std::chrono;
  return duration_cast<microseconds>(system_clock::now().time_since_epoch()).count();
}

Heartbeat::Heartbeat(lcm::LCM& lcm, std::string name, std::string channel)
    : lcm_(lcm), name_(std::move(name)), channel_(std::move(channel)) {}

int64_t Heartbeat::counter(const std::string& c) const {
  auto it = counters_.find(c);
  return it == counters_.end() ? 0 : it->second;
}

void Heartbeat::maybe_publish(int64_t now_utime, bool force) {
  if (!force && now_utime - last_utime_ < 1000000) return;
  last_utime_ = now_utime;
  tiltmap_lcm::heartbeat_t msg;
  msg.utime = now_utime;
  msg.name = name_;
  msg.pid = static_cast<int32_t>(getpid());
  msg.seq = ++seq_;
  msg.state = state_;
  msg.detail = detail_;
  for (auto& [k, v] : counters_) {
    msg.counter_names.push_back(k);
    msg.counter_values.push_back(v);
  }
  msg.ncounters = static_cast<int32_t>(msg.counter_names.size());
  lcm_.publish(channel_, &msg);
}

}  // namespace tiltmap
