// tiltmap-mls-map: the MLS map server (README.md).
//   tiltmap-mls-map --config services/mls_map/mls_map.toml [--set key=value ...]
//   tiltmap-mls-map --config ... --replay LOG [--replay-out FILE] [--holdout 5]
#include <cstdio>
#include <cstring>
#include <string>
#include <vector>

#include "map_server.h"
#include "replay.h"
#include "tiltmap/config.h"
#include "tiltmap/log.h"
#include "tiltmap/service.h"

int main(int argc, char** argv) {
  std::string replay, replay_out;
  int holdout = 5;
  std::vector<char*> rest{argv[0]};
  for (int k = 1; k < argc; ++k) {
    if (!std::strcmp(argv[k], "--replay") && k + 1 < argc)
      replay = argv[++k];
    else if (!std::strcmp(argv[k], "--replay-out") && k + 1 < argc)
      replay_out = argv[++k];
    else if (!std::strcmp(argv[k], "--holdout") && k + 1 < argc)
      holdout = std::atoi(argv[++k]);
    else
      rest.push_back(argv[k]);
  }
  try {
    tiltmap::Config config = tiltmap::Config::from_args(static_cast<int>(rest.size()), rest.data());
    config.add_usage(config.program() +
                     " [--config FILE] [--set KEY=VALUE]... --replay LOG [--replay-out FILE] "
                     "[--holdout N]   (offline: insert a log's POINTS, print figures; takes the service's "
                     "file and reads its map keys, with no unknown-key check)");
    // The offline replay is a measuring tool, not the service: it takes the service's file whole
    // (checkpoints, channels, ...) and uses only the map's keys, so it does not check for unknown ones.
    if (!replay.empty() && !config.help_requested())
      return tiltmap::mls::run_replay(config, replay, replay_out, holdout);
    tiltmap::Service svc("mls_map", config);
    tiltmap::mls::MapServer server(svc, config);
    const bool restore = config.get_bool("restore", true);
    if (!svc.end_startup()) return 0;  // --help printed; a bad key refused before any checkpoint is read
    if (restore) server.restore();
    int rc = svc.run([&](int64_t now) { server.tick(now); }, 20);
    server.shutdown();
    return rc;
  } catch (const std::exception& e) {
    tiltmap::log_error(e.what());
    return 1;
  }
}
