// Log lines on stderr, one per event, prefixed with the service name.  The supervisor keeps one
// log file per service.  `log_once` prints the first occurrence of a kind of problem and then
// every power of two, so a flood of bad input cannot flood the log but is never silent.
#pragma once
#include <cstdint>
#include <string>

namespace tiltmap {

void set_log_name(const std::string& name);
// Quiet: nothing is printed (a service started only to print its --help).
void set_log_quiet(bool quiet);
void log_info(const std::string& message);
void log_warn(const std::string& message);
void log_error(const std::string& message);
// Logs `message` the 1st, 2nd, 4th, 8th ... time `kind` happens; returns the count so far.
int64_t log_once(const std::string& kind, const std::string& message);

}  // namespace tiltmap
