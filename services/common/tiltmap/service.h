// The thin process shell around a stage's library: the LCM bus from the config, a heartbeat,
// clean exit on SIGINT/SIGTERM, and a loop that dispatches messages.
//
//   tiltmap::Service svc("mls_map", config);
//   svc.lcm().subscribe("POINTS", &Handler::on_points, &handler);
//   return svc.run([&](int64_t now) { ... periodic work ... });
#pragma once
#include <functional>
#include <memory>
#include <string>

#include <lcm/lcm-cpp.hpp>

#include "tiltmap/config.h"
#include "tiltmap/heartbeat.h"
#include "tiltmap/log.h"

namespace tiltmap {

class Service {
 public:
  // Throws ConfigError / std::runtime_error when the bus cannot be opened.
  Service(const std::string& default_name, const Config& config);

  lcm::LCM& lcm() { return *lcm_; }
  Heartbeat& heartbeat() { return *heartbeat_; }
  const std::string& name() const { return name_; }
  const Config& config() const { return config_; }

  // Counts a rejected input under `counter` and logs it (rate-limited by log_once).
  void reject(const std::string& counter, const std::string& why);

  // Dispatches messages until SIGINT/SIGTERM; `on_tick(now)` runs at least every `tick_ms`.
  // Returns the process exit code.
  int run(const std::function<void(int64_t)>& on_tick = {}, int tick_ms = 50);
  static bool stop_requested();

 private:
  std::string name_;
  Config config_;
  std::unique_ptr<lcm::LCM> lcm_;
  std::unique_ptr<Heartbeat> heartbeat_;
};

}  // namespace tiltmap
