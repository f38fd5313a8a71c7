// Offline processing of a recorded log at full speed: every POINTS message of the log
// into a fresh grid, timed on one core, then the same figures as the benchmark.
#pragma once
#include <string>

#include "tiltmap/config.h"

namespace tiltmap::mls {

// Prints `name: value unit` lines; writes the final map as a checkpoint file to `out_path` when
// not empty.  `holdout` > 1: also the ray consistency of every holdout-th scan against a map built
// without them.  Returns the process exit code.
int run_replay(const Config& config, const std::string& log_path, const std::string& out_path, int holdout);

}  // namespace tiltmap::mls
