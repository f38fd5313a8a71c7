// tiltmap-sync: laser scans + PTU moves + robot poses -> world points (POINTS), and sweeps.
//   tiltmap-sync --config services/sync/sync.toml [--set sync.algorithm=2 ...] [--calibration FILE]
#include <exception>
#include <iostream>

#include "sync_options.h"
#include "sync_process.h"
#include "tiltmap/config.h"
#include "tiltmap/service.h"

int main(int argc, char** argv) {
  try {
    tiltmap::Config config = tiltmap::Config::from_args(argc, argv);
    tiltmap::sync::SyncOptions options = tiltmap::sync::SyncOptions::from_config(config);
    tiltmap::Service svc("sync", config);
    tiltmap::sync::SyncProcess sync(svc, options);
    sync.subscribe();
    // Every key is read by now: --help prints them, an unknown one is refused before the lost
    // sweep's state file is touched.
    if (!svc.end_startup()) return 0;
    sync.report_lost_sweep();
    const tiltmap::sync::Calibration& cal = options.converter.calibration;
    svc.heartbeat().set_detail("algorithm " + std::to_string(static_cast<int>(options.converter.algorithm)) +
                               (cal.source.empty() ? "" : ", calibration " + cal.source));
    if (!cal.source.empty()) std::cerr << "sync: calibration " << cal.describe() << "\n";
    return svc.run([&](int64_t now) { sync.on_tick(now); }, 20);
  } catch (const std::exception& e) {
    std::cerr << "sync: " << e.what() << "\n";
    return 2;
  }
}
