// This thread's CPU time: what the benchmarks and the offline replay report, since on a shared
// machine (other builds, a VM's stolen time) the wall clock also counts the neighbours.
#pragma once
#include <ctime>

namespace tiltmap {

inline double thread_cpu_seconds() {
  timespec ts{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return static_cast<double>(ts.tv_sec) + static_cast<double>(ts.tv_nsec) * 1e-9;
}

}  // namespace tiltmap
