#include "tiltmap/service.h"

#include <atomic>
#include <cerrno>
#include <climits>
#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <stdexcept>

namespace tiltmap {
namespace {
std::atomic<bool> g_stop{false};
void on_signal(int) { g_stop = true; }

// The heartbeat's name: `name` from the config, else the one the supervisor gave the program
// ($TILTMAP_SERVICE_NAME: a C++ stage swapped in for another under that stage's name), else the
// program's own (the same order as the Python stage kit, tiltmap/stage.py).
std::string service_name(const std::string& default_name, const Config& config) {
  const char* given = std::getenv("TILTMAP_SERVICE_NAME");
  return config.get_string("name", given && *given ? std::string(given) : default_name);
}
}  // namespace

Service::Service(const std::string& default_name, const Config& config)
    : name_(service_name(default_name, config)), config_(config) {
  set_log_name(name_);
  std::string url = lcm_url(config);
  if (config.help_requested()) {
    // --help: the same start-up, on a bus of this process only, silently (service.h).
    set_log_quiet(true);
    url = "memq://";
  }
  lcm_ = std::make_unique<lcm::LCM>(url);
  if (!lcm_->good()) throw std::runtime_error("cannot open the LCM bus at " + url);
  heartbeat_ = std::make_unique<Heartbeat>(*lcm_, name_, config.get_string("heartbeat_channel", "HEARTBEAT"));
  if (config.help_requested()) return;
  std::signal(SIGINT, on_signal);
  std::signal(SIGTERM, on_signal);
  log_info("started on " + url);
}

bool Service::end_startup() {
  if (startup_ended_) return !help_mode();
  startup_ended_ = true;
  if (help_mode()) {
    std::fputs(config_.usage().c_str(), stdout);
    std::fflush(stdout);
    return false;
  }
  config_.check_known();
  return true;
}

void Service::reject(const std::string& counter, const std::string& why) {
  heartbeat_->count(counter);
  log_once(counter, why);
}

bool Service::stop_requested() { return g_stop; }

int Service::handle_one(int timeout_ms) {
  try {
    return lcm_->handleTimeout(timeout_ms);
  } catch (const std::exception& e) {
    // A handler that let an exception out (a message that decodes but lies): count it, keep serving.
    reject("handler_exceptions", std::string("a message handler failed: ") + e.what());
    return 1;
  }
}

int Service::drain_pending(int max_messages, int64_t until_wall_us) {
  int handled = 0;
  while (handled < max_messages && !g_stop && wall_utime() < until_wall_us && handle_one(0) > 0) ++handled;
  return handled;
}

int Service::run(const std::function<void(int64_t)>& on_tick, int tick_ms) {
  if (!end_startup()) return 0;
  heartbeat_->maybe_publish(wall_utime(), true);
  while (!g_stop) {
    const int r = handle_one(tick_ms);
    // What is already waiting goes before the tick, which judges timeouts by the clock (a stall
    // leaves a backlog).  For at most tick_ms, so a flood cannot starve the tick.
    if (r > 0) drain_pending(INT_MAX, wall_utime() + int64_t{tick_ms} * 1000);
    if (r < 0) {
      if (g_stop || errno == EINTR) continue;  // a signal interrupted the wait
      log_error("LCM receive failed; stopping");
      return 2;
    }
    int64_t now = wall_utime();
    if (on_tick) on_tick(now);
    heartbeat_->maybe_publish(now);
  }
  heartbeat_->set_state("stopping");
  heartbeat_->maybe_publish(wall_utime(), true);
  log_info("stopping on signal");
  return 0;
}

}  // namespace tiltmap
