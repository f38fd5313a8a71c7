#include "tiltmap/log.h"

#include <cstdio>
#include <map>
#include <mutex>

namespace tiltmap {
namespace {
std::string g_name = "tiltmap";
std::mutex g_mutex;
std::map<std::string, int64_t> g_kinds;
bool g_quiet = false;

void emit(const char* level, const std::string& message) {
  std::lock_guard<std::mutex> lock(g_mutex);
  if (g_quiet) return;
  std::fprintf(stderr, "%s %s: %s\n", g_name.c_str(), level, message.c_str());
  std::fflush(stderr);
}
}  // namespace

void set_log_name(const std::string& name) { g_name = name; }
void set_log_quiet(bool quiet) {
  std::lock_guard<std::mutex> lock(g_mutex);
  g_quiet = quiet;
}
void log_info(const std::string& message) { emit("info", message); }
void log_warn(const std::string& message) { emit("warning", message); }
void log_error(const std::string& message) { emit("error", message); }

int64_t log_once(const std::string& kind, const std::string& message) {
  int64_t n;
  {
    std::lock_guard<std::mutex> lock(g_mutex);
    n = ++g_kinds[kind];
  }
  if ((n & (n - 1)) == 0) emit("warning", message + " [" + kind + " x" + std::to_string(n) + "]");
  return n;
}

}  // namespace tiltmap
