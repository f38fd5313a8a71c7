// tiltmap-projection2d: MLS_SNAPSHOT in, NAV_GRID out (docs/design.md §6.2).  A thin shell around
// project() and the NAV_GRID codec; PROJECTION_PARAMS re-projects the last snapshot, ROBOT_POSE
// says where the robot stands (its ground is grown from there).
#include <cmath>
#include <cstdio>
#include <memory>
#include <optional>
#include <string>
#include <tiltmap_lcm/mls_snapshot_t.hpp>
#include <tiltmap_lcm/nav_grid_t.hpp>
#include <tiltmap_lcm/pose2d_t.hpp>
#include <tiltmap_lcm/projection_params_t.hpp>

#include "nav_grid_codec.h"
#include "projection.h"
#include "snapshot_decoder.h"
#include "tiltmap/config.h"
#include "tiltmap/service.h"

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
  if (rule == "ignore")
    p.traversable = tp::TraversableRule::kIgnore;
  else if (rule == "require")
    p.traversable = tp::TraversableRule::kRequire;
  else if (rule == "auto")
    p.traversable = tp::TraversableRule::kAuto;
  else
    throw tiltmap::ConfigError("projection2d.traversable must be ignore, require or auto");
  std::string ground = c.get_string("projection2d.ground", "reachable");
  if (ground == "reachable")
    p.ground = tp::GroundRule::kReachable;
  else if (ground == "floor")
    p.ground = tp::GroundRule::kNominalFloor;
  else
    throw tiltmap::ConfigError("projection2d.ground must be reachable or floor");
  p.max_slope_deg = c.get_double("max_slope", 15.0);
  p.footprint_radius_m = c.get_double("projection2d.footprint_radius", 200.0) / 1000.0;
  p.seed_radius_m = c.get_double("projection2d.seed_radius", 3000.0) / 1000.0;
  // The run's configured pose (docs/design.md §7: robot_pos_x/y, mm), until a ROBOT_POSE says otherwise.
  if (c.has("robot_pos_x") || c.has("robot_pos_y")) {
    if (!(c.has("robot_pos_x") && c.has("robot_pos_y")))
      throw tiltmap::ConfigError("projection2d: robot_pos_x and robot_pos_y go together");
    p.has_pose = true;
    p.robot_x_m = c.get_double("robot_pos_x", 0.0) / 1000.0;
    p.robot_y_m = c.get_double("robot_pos_y", 0.0) / 1000.0;
  }
  if (p.scan_gap_cells < 0 || p.scan_gap_cells > 100 || p.obstacle_gap_cells < 0 || p.obstacle_gap_cells > 100)
    throw tiltmap::ConfigError("projection2d.scan_gap, obstacle_gap: 0..100 cells");
  if (!(p.step_height_m >= 0 && p.robot_size_m > p.step_height_m))
    throw tiltmap::ConfigError("projection2d: robot_size must exceed step_height >= 0");
  if (!(p.max_slope_deg > 0 && p.max_slope_deg <= 90))
    throw tiltmap::ConfigError("projection2d: max_slope must be in (0, 90] degrees");
  if (!(p.footprint_radius_m >= 0 && p.footprint_radius_m <= 5 && p.seed_radius_m > 0 && p.seed_radius_m <= 50))
    throw tiltmap::ConfigError("projection2d: footprint_radius 0..5000 mm, seed_radius 1..50000 mm");
  if (p.has_pose && !(std::isfinite(p.robot_x_m) && std::isfinite(p.robot_y_m)))
    throw tiltmap::ConfigError("projection2d: robot_pos_x/y must be finite");
  return p;
}

class Projection2d {
 public:
  Projection2d(tiltmap::Service& svc, tp::ProjectionParams p)
      : svc_(svc),
        params_(p),
        grid_channel_(svc.config().get_string("projection2d.grid_channel", "NAV_GRID")),
        compress_(svc.config().get_bool("projection2d.compress", true)) {}

  void on_snapshot(const lcm::ReceiveBuffer*, const std::string&, const tiltmap_lcm::mls_snapshot_t* s) {
    svc_.heartbeat().count("snapshots_in");
    try {
      decoder_.decode(*s);
    } catch (const std::exception& e) {
      svc_.reject("rejected_snapshot", e.what());
      return;
    }
    if (last_seq_ && s->seq <= *last_seq_)
      svc_.heartbeat().count("snapshot_seq_not_increasing");
    else if (last_seq_ && s->seq > *last_seq_ + 1)
      svc_.heartbeat().count("snapshots_missed", s->seq - *last_seq_ - 1);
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

  // The robot's position: the next grid grows its ground from there.  A grid that could not be
  // made for the last pose (or had none) is made again at once, at most once a second of the
  // poses' own clock.
  void on_pose(const lcm::ReceiveBuffer*, const std::string&, const tiltmap_lcm::pose2d_t* m) {
    if (!(std::isfinite(m->x) && std::isfinite(m->y) && std::fabs(m->x) < 1e5 && std::fabs(m->y) < 1e5)) {
      svc_.reject("rejected_pose", "ROBOT_POSE with a non-finite or absurd position");
      return;
    }
    svc_.heartbeat().count("poses_in");
    const bool moved = !params_.has_pose || params_.robot_x_m != m->x || params_.robot_y_m != m->y;
    params_.has_pose = true;
    params_.robot_x_m = m->x;
    params_.robot_y_m = m->y;
    if (moved && have_map_ && last_status_ != tp::GridStatus::kOk &&
        (last_pose_retry_utime_ == 0 || m->utime - last_pose_retry_utime_ >= 1000000 ||
         m->utime < last_pose_retry_utime_)) {
      last_pose_retry_utime_ = m->utime;
      publish();
    }
  }

 private:
  void publish() {
    try {
      tp::project_into(decoder_.body(), params_, grid_);
      if (grid_.rejected_blocks)
        svc_.reject("rejected_blocks",
                    std::to_string(grid_.rejected_blocks) + " blocks outside the region or not finite");
      // The grid's time is the snapshot's: no wall clock in the data path (docs/design.md §2).
      encoder_.encode(grid_, params_, snapshot_seq_, snapshot_utime_, compress_, msg_);
      svc_.lcm().publish(grid_channel_, &msg_);
      svc_.heartbeat().count("grids_out");
      if (!tp::status_usable(grid_.status)) svc_.heartbeat().count("grids_without_ground");
      if (grid_.status != last_status_ || grid_.status_detail != last_detail_) {
        // Said once per change: an error grid is all unknown, and this is why.
        const std::string line = std::string("grid status: ") + tp::status_name(grid_.status) +
                                 (grid_.status_detail.empty() ? "" : ": " + grid_.status_detail);
        if (tp::status_usable(grid_.status))
          tiltmap::log_info(line);
        else
          tiltmap::log_warn(line);
        last_status_ = grid_.status;
        last_detail_ = grid_.status_detail;
      }
      char detail[200];
      std::snprintf(detail, sizeof detail, "%dx%d %s free %d obstacle %d negative %d unknown %d", grid_.width,
                    grid_.height, tp::status_name(grid_.status), grid_.counts[tp::kFree], grid_.counts[tp::kObstacle],
                    grid_.counts[tp::kNegative], grid_.counts[tp::kUnknown]);
      svc_.heartbeat().set_detail(detail);
    } catch (const std::exception& e) {
      svc_.reject("projection_failed", e.what());
    }
  }

  tiltmap::Service& svc_;
  tp::ProjectionParams params_;
  std::string grid_channel_;
  bool compress_;
  tp::SnapshotDecoder decoder_;
  tp::NavGrid grid_;            // kept between snapshots: its buffers are reused
  tp::NavGridEncoder encoder_;  // likewise MRPT's grid
  tiltmap_lcm::nav_grid_t msg_;
  bool have_map_ = false;
  std::optional<int64_t> last_seq_;
  int64_t snapshot_seq_ = -1, snapshot_utime_ = 0;
  tp::GridStatus last_status_ = tp::GridStatus::kOk;
  std::string last_detail_;
  int64_t last_pose_retry_utime_ = 0;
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
    svc.subscribe_checked(config.get_string("projection2d.pose_channel", "ROBOT_POSE"), &Projection2d::on_pose, &stage);
    svc.heartbeat().set_state("ready");
    return svc.run();
  } catch (const std::exception& e) {
    std::fprintf(stderr, "projection2d: %s\n", e.what());
    return 1;
  }
}
