// The thin process shell around a stage's library: the LCM bus from the config, a heartbeat,
// clean exit on SIGINT/SIGTERM, and a loop that dispatches messages.
//
//   tiltmap::Service svc("mls_map", config);
//   svc.lcm().subscribe("POINTS", &Handler::on_points, &handler);
//   return svc.run([&](int64_t now) { ... periodic work ... });
//
// --help: the service starts as usual (so that every key it reads is declared, config.h) but on
// an in-process bus (memq://, nothing on the network) and without logging; end_startup() — or
// run() — then prints the usage with every key and its default instead of serving.  Otherwise
// end_startup() refuses any key in the file or on the command line that the start-up did not
// read.
#pragma once
#include <cstdint>
#include <exception>
#include <functional>
#include <lcm/lcm-cpp.hpp>
#include <memory>
#include <string>
#include <type_traits>
#include <vector>

#include "tiltmap/config.h"
#include "tiltmap/heartbeat.h"
#include "tiltmap/log.h"

namespace tiltmap {

class Service {
 public:
  // Throws ConfigError / std::runtime_error when the bus cannot be opened.
  Service(const std::string& default_name, const Config& config);

  // The end of start-up parsing, once every key the service reads has been read: with --help
  // prints the usage on stdout and returns false (main() then returns 0 without serving);
  // otherwise throws ConfigError for a key nothing read (Config::check_known) and returns true.
  // run() calls it when main() has not; a main() with work between its parsing and run() that
  // must not happen on a bad configuration (or under --help) calls it first.
  bool end_startup();
  bool help_mode() const { return config_.help_requested(); }

  lcm::LCM& lcm() { return *lcm_; }
  Heartbeat& heartbeat() { return *heartbeat_; }
  const std::string& name() const { return name_; }
  const Config& config() const { return config_; }

  // Counts a rejected input under `counter` and logs it (rate-limited by log_once).
  void reject(const std::string& counter, const std::string& why);

  // Like lcm::LCM::subscribe(channel, &C::method, obj) for a typed handler, but the message is
  // decoded here: one that does not decode as T (a short buffer, another type's hash, a negative
  // array length, which makes the generated code throw) is counted under the one counter every
  // service uses for it, "rejected_decode", and logged with its channel and size instead of being
  // dropped silently inside LCM.  Every C++ subscription goes through here.  The handler takes the
  // message as `const T*` or, to move from it, as `T*` (with the buffer and the channel), or as
  // `const T&` alone.  queue_capacity > 0 bounds the messages LCM keeps waiting on the channel.
  template <class M, class C>  // M: T or const T
  void subscribe_checked(const std::string& channel,
                         void (C::*method)(const lcm::ReceiveBuffer*, const std::string&, M*), C* obj,
                         int queue_capacity = 0) {
    subscribe_decoded<std::remove_const_t<M>>(
        channel,
        [method, obj](const lcm::ReceiveBuffer* rbuf, const std::string& ch, std::remove_const_t<M>* msg) {
          (obj->*method)(rbuf, ch, msg);
        },
        queue_capacity);
  }
  template <class T, class C>
  void subscribe_checked(const std::string& channel, void (C::*method)(const T&), C* obj, int queue_capacity = 0) {
    subscribe_decoded<T>(
        channel, [method, obj](const lcm::ReceiveBuffer*, const std::string&, T* msg) { (obj->*method)(*msg); },
        queue_capacity);
  }

  // Dispatches messages until SIGINT/SIGTERM; `on_tick(now)` runs at least every `tick_ms`.
  // Returns the process exit code.
  int run(const std::function<void(int64_t)>& on_tick = {}, int tick_ms = 50);
  static bool stop_requested();
  // Handles the messages already waiting (at most max_messages, until until_wall_us, without
  // waiting for more); a handler's exception is counted as in run().  Returns how many.
  int drain_pending(int max_messages = 100000, int64_t until_wall_us = INT64_MAX);

 private:
  // One handleTimeout(timeout_ms); a handler's exception is counted and reads as "handled one".
  int handle_one(int timeout_ms);

  std::string name_;
  Config config_;
  bool startup_ended_ = false;
  std::unique_ptr<lcm::LCM> lcm_;
  std::unique_ptr<Heartbeat> heartbeat_;
  template <class T, class F>
  void subscribe_decoded(const std::string& channel, F handler, int queue_capacity) {
    auto raw = std::make_unique<RawHandler>();
    raw->fn = [this, handler](const lcm::ReceiveBuffer* rbuf, const std::string& ch) {
      T msg;
      int used = -1;
      try {
        used = msg.decode(rbuf->data, 0, static_cast<int>(rbuf->data_size));
      } catch (const std::exception&) {
        used = -1;
      }
      if (used < 0) {
        reject("rejected_decode", "a message on " + ch + " does not decode as " + T::getTypeName() + " (" +
                                      std::to_string(rbuf->data_size) + " bytes)");
        return;
      }
      handler(rbuf, ch, &msg);
    };
    lcm::Subscription* sub = lcm_->subscribe(channel, &RawHandler::handle, raw.get());
    if (queue_capacity > 0) sub->setQueueCapacity(queue_capacity);
    raw_handlers_.push_back(std::move(raw));
  }
  struct RawHandler {
    std::function<void(const lcm::ReceiveBuffer*, const std::string&)> fn;
    void handle(const lcm::ReceiveBuffer* rbuf, const std::string& channel) { fn(rbuf, channel); }
  };
  std::vector<std::unique_ptr<RawHandler>> raw_handlers_;
};

}  // namespace tiltmap
