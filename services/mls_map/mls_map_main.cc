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
    if (!std::strcmp(argv[k], "--replay") && k + 1 < argc) replay = argv[++k];
    else if (!std::strcmp(argv[k], "--replay-out") && k + 1 < argc) replay_out = argv[++k];
    else if (!std::strcmp(argv[k], "--holdout") && k + 1 < argc) holdout = std::atoi(argv[++k]);
    else if (!std::strcmp(argv[k], "--help") || !std::strcmp(argv[k], "-h")) {
      std::printf("usage: tiltmap-mls-map --config FILE [--set key=value]... [--replay LOG [--replay-out FILE] [--holdout N]]\n");
      return 0;
    } else rest.push_back(argv[k]);
  }
  try {
    tiltmap::Config config = tiltmap::Config::from_args(static_cast<int>(rest.size()), rest.data());
    if (!replay.empty()) return tiltmap::mls::run_replay(config, replay, replay_out, holdout);
    tiltmap::Service svc("mls_map", config);
    tiltmap::mls::MapServer server(svc, config);
    if (config.get_bool("restore", true)) server.restore();
    int rc = svc.run([&](int64_t now) { server.tick(now); }, 20);
    server.shutdown();
    return rc;
  } catch (const std::exception& e) {
    tiltmap::log_error(e.what());
    return 1;
  }
}
