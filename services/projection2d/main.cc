// tiltmap-projection2d: MLS_SNAPSHOT in, NAV_GRID out (docs/design.md §6).  A thin shell around
// project() and the NAV_GRID codec; PROJECTION_PARAMS re-projects the last snapshot.
#include <cmath>
#include <cstdio>
#include <memory>
#include <optional>
#include <string>

#include <tiltmap_lcm/mls_snapshot_t.hpp>
#include <tiltmap_lcm/nav_grid_t.hpp>
#include <tiltmap_lcm/projection_params_t.hpp>

#include "nav_grid_codec.h"
#include "projection.h"
#include "tiltmap/config.h"
#include "tiltmap/service.h"
#include "tiltmap/snapshot.h"

namespace tp = tiltmap::projection2d;

namespace {

tp::ProjectionParams params_from(const tiltmap::Config& c) {
  tp::ProjectionParams p;
  // docs/design.md §7 names at the top level (the supervisor passes --set robot_size=...).
  p.robot_size_m = c.get_double("robot_size", 500.0) / 1000.0;
  p.step_height_m = c.get_double("step_height", 100.0) / 1000.0;
  p.floor_z_m = c.get_double("floor_z", 0.0) / 1000.0;
  p.scan_gap_cells = static_cast<int>(c.get_int("projection2d.scan_gap", 8));
  p.obstacle_gap_cells = static_cast<int>(c.get_int("projection2d.obstacle_gap", 4));
  std::string rule = c.get_string("projection2d.traversable", "ignore");
  if (rule == "ignore") p.traversable = tp::TraversableRule::kIgnore;
  else if (rule == "require") p.traversable = tp::TraversableRule::kRequire;
  else if (rule == "auto") p.traversable = tp::TraversableRule::kAuto;
  else throw tiltmap::ConfigError("projection2d.traversable must be ignore, require or auto");
  if (p.scan_gap_cells < 0 || p.scan_gap_cells > 100 || p.obstacle_gap_cells < 0 || p.obstacle_gap_cells > 100)
    throw tiltmap::ConfigError("projection2d.scan_gap, obstacle_gap: 0..100 cells");
  if (!(p.step_height_m >= 0 && p.robot_size_m > p.step_height_m))
    throw tiltmap::ConfigError("projection2d: robot_size must exceed step_height >= 0");
  return p;
}

class Projection2d {
 public:
  Projection2d(tiltmap::Service& svc, tp::ProjectionParams p)
      : svc_(svc), params_(p),
        grid_channel_(svc.config().get_string("projection2d.grid_channel", "NAV_GRID")),
        compress_(svc.config().get_bool("projection2d.compress", true)) {}

  void on_snapshot(const lcm::ReceiveBuffer*, const std::string&, const tiltmap_lcm::mls_snapshot_t* s) {
    svc_.heartbeat().count("snapshots_in");
    try {
      map_ = tiltmap::decode_snapshot(*s);
    } catch (const std::exception& e) {
      svc_.reject("rejected_snapshot", e.what());
      return;
    }
    if (last_seq_ && s->seq <= *last_seq_) svc_.heartbeat().count("snapshot_seq_not_increasing");
    else if (last_seq_ && s->seq > *last_seq_ + 1) svc_.heartbeat().count("snapshots_missed", s->seq - *last_seq_ - 1);
    last_seq_ = s->seq;
    snapshot_seq_ = s->seq;
    snapshot_utime_ = s->utime;
    have_map_ = true;
    publish();
  }

  void on_params(const lcm::ReceiveBuffer*, const std::string&, const tiltmap_lcm::projection_params_t* m) {
    tp::ProjectionParams p = params_;
    if (!std::isnan(m->robot_size_m)) p.robot_size_m = m->robot_size_m;
    if (!std::isnan(m->step_height_m)) p.step_height_m = m->step_height_m;
    if (!(std::isfinite(p.robot_size_m) && std::isfinite(p.step_height_m) && p.step_height_m >= 0 &&
          p.robot_size_m > p.step_height_m && p.robot_size_m < 100)) {
      svc_.reject("rejected_params", "projection params refused: robot_size must exceed step_height >= 0");
      return;
    }
    svc_.heartbeat().count("params_in");
    params_ = p;
    tiltmap::log_info("robot_size " + std::to_string(p.robot_size_m) + " m, step_height " +
                      std::to_string(p.step_height_m) + " m");
    if (have_map_) publish();
  }

 private:
  void publish() {
    try {
      tp::NavGrid g = tp::project(map_, params_);
      if (g.rejected_blocks) svc_.reject("rejected_blocks", std::to_string(g.rejected_blocks) +
                                                                " blocks outside the region or not finite");
      // The grid's time is the snapshot's: no wall clock in the data path (docs/design.md §2).
      tiltmap_lcm::nav_grid_t msg = tp::make_nav_grid_message(g, params_, snapshot_seq_, snapshot_utime_, compress_);
      svc_.lcm().publish(grid_channel_, &msg);
      svc_.heartbeat().count("grids_out");
      char detail[160];
      std::snprintf(detail, sizeof detail, "%dx%d free %d obstacle %d negative %d unknown %d", g.width, g.height,
                    g.counts[tp::kFree], g.counts[tp::kObstacle], g.counts[tp::kNegative], g.counts[tp::kUnknown]);
      svc_.heartbeat().set_detail(detail);
    } catch (const std::exception& e) {
      svc_.reject("projection_failed", e.what());
    }
  }

  tiltmap::Service& svc_;
  tp::ProjectionParams params_;
  std::string grid_channel_;
  bool compress_;
  tiltmap_lcm::mls_block_list_t map_;
  bool have_map_ = false;
  std::optional<int64_t> last_seq_;
  int64_t snapshot_seq_ = -1, snapshot_utime_ = 0;
};

}  // namespace

int main(int argc, char** argv) {
  try {
    tiltmap::Config config = tiltmap::Config::from_args(argc, argv);
    tp::ProjectionParams params = params_from(config);
    tiltmap::Service svc("projection2d", config);
    Projection2d stage(svc, params);
    svc.subscribe_checked(config.get_string("projection2d.snapshot_channel", "MLS_SNAPSHOT"),
                        &Projection2d::on_snapshot, &stage);
    svc.subscribe_checked(config.get_string("projection2d.params_channel", "PROJECTION_PARAMS"),
                        &Projection2d::on_params, &stage);
    svc.heartbeat().set_state("ready");
    return svc.run();
  } catch (const std::exception& e) {
    std::fprintf(stderr, "projection2d: %s\n", e.what());
    return 1;
  }
}
