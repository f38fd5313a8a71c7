// tiltmap-nav: MRPT's navigation on the bus.  NAV_GRID (our grid, as MRPT's
// COccupancyGridMap2D), ROBOT_POSE and NAV_GOAL in; NAV_PATH (PlannerSimple2D), the reactive
// navigator's commanded velocities (NAV_CMD_VEL) and, in simulation, the simulated robot's pose
// (NAV_SIM_POSE) out.  The reactive navigator's robot and method come from MRPT's own .ini
// (nav.reactive_ini).  nav.mode = "robot": no simulator; ROBOT_POSE is the robot's odometry, and
// when it goes quiet for nav.odometry_timeout the command drops to zero and the navigation waits.
// A grid whose status says it cannot be used (no ground where the robot is) is not planned on,
// and a goal the grid calls an obstacle (a table top, a wall) or a drop (a pit, stairs down) is
// refused with the reason, before MRPT is asked.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <memory>
#include <string>
#include <tiltmap_lcm/nav_grid_t.hpp>
#include <tiltmap_lcm/nav_path_t.hpp>
#include <tiltmap_lcm/pose2d_t.hpp>
#include <vector>

#include "nav_core.h"
#include "nav_grid_codec.h"
#include "tiltmap/config.h"
#include "tiltmap/service.h"

namespace tn = tiltmap::nav;

namespace {

// A pose2d_t at `pose` with velocities (vx, vy, omega) in the robot frame.
tiltmap_lcm::pose2d_t pose_message(int64_t utime, const mrpt::math::TPose2D& pose, double vx, double vy, double omega) {
  tiltmap_lcm::pose2d_t m{};
  m.utime = utime;
  m.x = pose.x;
  m.y = pose.y;
  m.theta = pose.phi;
  m.vx = vx;
  m.vy = vy;
  m.omega = omega;
  return m;
}

bool finite_pose(const tiltmap_lcm::pose2d_t& p) {
  return std::isfinite(p.x) && std::isfinite(p.y) && std::isfinite(p.theta) && std::fabs(p.x) < 1e5 &&
         std::fabs(p.y) < 1e5;
}

class NavService {
 public:
  // Reads every key it uses; start() then builds the navigator (after Service::end_startup(), so
  // that --help and a misspelt key are answered before the .ini is read).
  NavService(tiltmap::Service& svc, const tn::NavParams& p)
      : svc_(svc),
        params_(p),
        path_channel_(svc.config().get_string("nav.path_channel", "NAV_PATH")),
        cmd_channel_(svc.config().get_string("nav.cmd_channel", "NAV_CMD_VEL")),
        sim_pose_channel_(svc.config().get_string("nav.sim_pose_channel", "NAV_SIM_POSE")),
        realtime_factor_(svc.config().get_double("nav.realtime_factor", 1.0)),
        max_steps_per_tick_(static_cast<int>(svc.config().get_int("nav.max_steps_per_tick", 40))),
        odometry_timeout_us_(static_cast<int64_t>(svc.config().get_double("nav.odometry_timeout", 0.5) * 1e6)) {
    const auto& c = svc.config();
    start_ = {c.get_double("robot_pos_x", 2000.0) / 1000.0, c.get_double("robot_pos_y", 3000.0) / 1000.0,
              c.get_double("robot_angle", 0.0) * M_PI / 180.0};
    if (!(odometry_timeout_us_ > 0)) throw tiltmap::ConfigError("nav.odometry_timeout must be positive (s)");
  }

  // Loads the .ini (a clear error naming the file when it is missing or MRPT refuses it).
  void start(const tn::ReactiveIni& ini) {
    nav_ = std::make_unique<tn::GridNavigator>(params_, ini);
    params_ = nav_->params();
    nav_->set_pose(start_);
    tiltmap::log_info(std::string(params_.simulate ? "simulated " : "real ") + tn::kinematics_name(nav_->kinematics()) +
                      " robot, reactive navigator from " + ini.path);
    for (const auto& note : nav_->config_notes()) tiltmap::log_info("  " + note);
  }

  void on_grid(const lcm::ReceiveBuffer*, const std::string&, const tiltmap_lcm::nav_grid_t* m) {
    svc_.heartbeat().count("grids_in");
    namespace tp = tiltmap::projection2d;
    try {
      auto d = tp::decode_nav_grid_message(*m);
      if (!tp::status_usable(d.grid.status)) {
        // All unknown by construction: planning on it would drive anywhere.  Keep the last good
        // grid's classes out of it too: the robot is not where that grid thought.
        svc_.heartbeat().count("grids_unusable");
        grid_error_ = std::string(tp::status_name(d.grid.status)) +
                      (d.grid.status_detail.empty() ? "" : ": " + d.grid.status_detail);
        tiltmap::log_warn("NAV_GRID not usable, not planning on it: " + grid_error_);
        return;
      }
      nav_->set_grid(d.occupancy);
      classes_ = std::move(d.grid);
      grid_error_.clear();
      grid_utime_ = m->utime;
    } catch (const std::exception& e) {
      svc_.reject("rejected_grid", e.what());
    }
  }

  void on_pose(const lcm::ReceiveBuffer*, const std::string&, const tiltmap_lcm::pose2d_t* m) {
    if (!finite_pose(*m)) {
      svc_.reject("rejected_pose", "ROBOT_POSE with a non-finite or absurd pose");
      return;
    }
    svc_.heartbeat().count("poses_in");
    if (!params_.simulate) {  // the robot's odometry: always the pose, velocities in the robot frame
      const double v[3] = {m->vx, m->vy, m->omega};
      const bool vel_ok = std::all_of(v, v + 3, [](double x) { return std::isfinite(x) && std::fabs(x) < 100; });
      if (!vel_ok) svc_.reject("rejected_odometry_velocity", "ROBOT_POSE with a non-finite or absurd velocity");
      nav_->set_odometry({m->x, m->y, m->theta},
                         vel_ok ? mrpt::math::TTwist2D(m->vx, m->vy, m->omega) : mrpt::math::TTwist2D(0, 0, 0));
      last_odometry_us_ = tiltmap::wall_utime();
      return;
    }
    if (nav_->state() != tn::NavState::kNavigating) nav_->set_pose({m->x, m->y, m->theta});
  }

  void on_goal(const lcm::ReceiveBuffer*, const std::string&, const tiltmap_lcm::pose2d_t* m) {
    if (!finite_pose(*m)) {
      svc_.reject("rejected_goal", "NAV_GOAL with a non-finite or absurd pose");
      return;
    }
    svc_.heartbeat().count("goals_in");
    tiltmap_lcm::nav_path_t out{};
    const auto start = nav_->pose();
    out.utime = m->utime;
    out.grid_utime = grid_utime_;
    out.start_x = start.x;
    out.start_y = start.y;
    out.goal_x = m->x;
    out.goal_y = m->y;
    out.robot_radius_m = static_cast<float>(params_.robot_radius_m);
    const std::string refusal = refuse(m->x, m->y);
    if (!refusal.empty()) {
      // Said plainly: the log, the heartbeat's detail, a counter, and a NAV_PATH not found.
      svc_.heartbeat().count("goals_refused");
      svc_.heartbeat().set_detail("goal refused: " + refusal);
      tiltmap::log_warn("goal refused: " + refusal);
    } else if (!nav_->has_grid()) {
      svc_.reject("goal_without_grid", "NAV_GOAL before any NAV_GRID: no path");
    } else if (!params_.simulate && last_odometry_us_ == 0) {
      svc_.reject("goal_without_odometry", "NAV_GOAL before any odometry on ROBOT_POSE: no start, no path");
    } else {
      tn::PlannedPath path;
      try {
        nav_->navigate_to({m->x, m->y}, &path);
      } catch (const std::exception& e) {
        svc_.reject("planner_failed", e.what());
      }
      out.found = path.found;
      out.length_m = static_cast<float>(path.length_m);
      for (const auto& p : path.points) {
        out.x.push_back(p.x);
        out.y.push_back(p.y);
      }
      if (!path.found) svc_.heartbeat().count("no_path");
    }
    out.npoints = static_cast<int32_t>(out.x.size());
    svc_.lcm().publish(path_channel_, &out);
    svc_.heartbeat().count("paths_out");
    last_wall_ = 0;
  }

  void tick(int64_t now_utime) {
    if (!params_.simulate) return robot_tick(now_utime);
    if (nav_->state() != tn::NavState::kNavigating) return;
    int steps = max_steps_per_tick_;
    if (realtime_factor_ > 0) {  // simulated time follows the wall clock, scaled
      if (last_wall_ == 0) last_wall_ = now_utime;
      budget_s_ += (now_utime - last_wall_) * 1e-6 * realtime_factor_;
      last_wall_ = now_utime;
      steps = std::min(max_steps_per_tick_, static_cast<int>(budget_s_ / params_.sim_dt_s));
      budget_s_ -= steps * params_.sim_dt_s;
    }
    for (int i = 0; i < steps && nav_->state() == tn::NavState::kNavigating; ++i) {
      nav_->step();
      publish_motion(now_utime);
    }
    set_state_detail();
    if (nav_->state() == tn::NavState::kReached) {
      svc_.heartbeat().count("goals_reached");
      for (int i = 0; i < 20; ++i) {  // the stop command takes effect: the last pose published is at rest
        nav_->step();
        publish_motion(now_utime);
        const auto v = nav_->velocity();
        if (std::hypot(v.vx, v.vy) < 0.01 && std::fabs(v.omega) < 0.01) break;
      }
    }
    if (nav_->state() == tn::NavState::kFailed) {
      svc_.heartbeat().count("goals_failed");
      tiltmap::log_warn("navigation failed: " + nav_->last_error());
    }
  }

  // Robot mode: one reactive step every nav.sim_dt of wall time on the latest odometry, its
  // command on NAV_CMD_VEL; while the odometry is older than nav.odometry_timeout, zeros instead
  // and the navigation waits (its nav.timeout does not count the wait).
  void robot_tick(int64_t now_utime) {
    if (nav_->state() != tn::NavState::kNavigating) return;
    if (last_wall_ == 0) last_wall_ = now_utime;
    budget_s_ = std::min(budget_s_ + (now_utime - last_wall_) * 1e-6, params_.sim_dt_s);
    last_wall_ = now_utime;
    if (budget_s_ < params_.sim_dt_s) return;
    budget_s_ -= params_.sim_dt_s;
    const int64_t quiet_us = now_utime - last_odometry_us_;
    if (quiet_us > odometry_timeout_us_) {
      if (paused_since_us_ == 0) {
        paused_since_us_ = now_utime;
        svc_.heartbeat().count("odometry_timeouts");
        char msg[160];
        std::snprintf(msg, sizeof msg,
                      "no odometry on ROBOT_POSE for %.2f s (nav.odometry_timeout %.2f s): "
                      "commanding zero velocity, navigation paused",
                      quiet_us * 1e-6, odometry_timeout_us_ * 1e-6);
        tiltmap::log_warn(msg);
      }
      nav_->hold();
      publish_command(now_utime);
      svc_.heartbeat().count("zero_commands");
      svc_.heartbeat().set_detail("nav paused: no odometry");
      return;
    }
    if (paused_since_us_ != 0) {
      const double paused_s = (now_utime - paused_since_us_) * 1e-6;
      nav_->paused_for(paused_s);
      paused_since_us_ = 0;
      char msg[96];
      std::snprintf(msg, sizeof msg, "odometry back after %.2f s: navigation resumed", paused_s);
      tiltmap::log_info(msg);
    }
    nav_->step();
    publish_command(now_utime);
    set_state_detail();
    if (nav_->state() == tn::NavState::kReached) svc_.heartbeat().count("goals_reached");
    if (nav_->state() == tn::NavState::kFailed) {
      svc_.heartbeat().count("goals_failed");
      tiltmap::log_warn("navigation failed: " + nav_->last_error());
    }
  }

 private:
  // Why a goal at (x, y) cannot be planned to on the grid, "" when it can.
  std::string refuse(double x, double y) const {
    namespace tp = tiltmap::projection2d;
    char where[64];
    std::snprintf(where, sizeof where, "(%.2f, %.2f)", x, y);
    if (!grid_error_.empty()) return std::string("no usable grid (") + grid_error_ + ")";
    if (classes_.width <= 0) return "";  // no grid yet: the caller says so
    const int ix = static_cast<int>(std::floor((x - classes_.x_min_m) / classes_.resolution_m));
    const int iy = static_cast<int>(std::floor((y - classes_.y_min_m) / classes_.resolution_m));
    if (ix < 0 || iy < 0 || ix >= classes_.width || iy >= classes_.height)
      return std::string("the goal ") + where + " is outside the grid";
    switch (classes_.classes[static_cast<size_t>(iy) * classes_.width + ix]) {
      case tp::kObstacle:
        return std::string("the goal ") + where +
               " is an obstacle for this robot: something it cannot pass reaches into its band there (a table "
               "top, a wall, a box), or it stands on ground it cannot reach";
      case tp::kNegative:
        return std::string("the goal ") + where +
               " is a drop: lower than a step below the ground around it (a pit, stairs down, over an edge)";
      default:
        return "";
    }
  }

  void set_state_detail() {
    svc_.heartbeat().set_detail(std::string("nav ") + tn::state_name(nav_->state()) +
                                (nav_->last_error().empty() ? "" : ": " + nav_->last_error()));
  }

  // Robot mode: the odometry's pose and the commanded velocity (robot frame) on NAV_CMD_VEL.
  void publish_command(int64_t now_utime) {
    const auto c = nav_->command();
    const auto cmd = pose_message(now_utime, nav_->pose(), c.vx, c.vy, c.omega);
    svc_.lcm().publish(cmd_channel_, &cmd);
    svc_.heartbeat().count("commands_out");
  }

  void publish_motion(int64_t now_utime) {
    const auto p = nav_->pose();
    const auto v = nav_->velocity();
    // Velocities in the robot frame (pose2d_t's convention).
    const double c = std::cos(p.phi), s = std::sin(p.phi);
    const auto pose = pose_message(now_utime, p, c * v.vx + s * v.vy, -s * v.vx + c * v.vy, v.omega);
    svc_.lcm().publish(sim_pose_channel_, &pose);
    svc_.lcm().publish(cmd_channel_, &pose);
    svc_.heartbeat().count("sim_steps");
  }

  tiltmap::Service& svc_;
  tn::NavParams params_;
  std::unique_ptr<tn::GridNavigator> nav_;
  mrpt::math::TPose2D start_{0, 0, 0};
  std::string path_channel_, cmd_channel_, sim_pose_channel_;
  double realtime_factor_;
  int max_steps_per_tick_;
  int64_t odometry_timeout_us_;
  int64_t last_odometry_us_ = 0;  // wall time of the last ROBOT_POSE (robot mode)
  int64_t paused_since_us_ = 0;   // robot mode: when the odometry went quiet, 0 while it is not
  int64_t grid_utime_ = 0, last_wall_ = 0;
  double budget_s_ = 0;
  tiltmap::projection2d::NavGrid classes_;  // the last usable grid's classes (for goal checks)
  std::string grid_error_;                  // why the last grid is not usable ("" when it is)
};

tn::NavParams params_from(const tiltmap::Config& c) {
  tn::NavParams p;
  p.robot_radius_m = c.get_double("nav.robot_radius", 200.0) / 1000.0;
  p.max_speed_m_s = c.get_double("nav.max_speed", 0.6);
  p.max_turn_deg_s = c.get_double("nav.max_turn", 90.0);
  p.goal_tolerance_m = c.get_double("nav.goal_tolerance", 150.0) / 1000.0;
  p.sim_dt_s = c.get_double("nav.sim_dt", 0.05);
  p.scan_range_m = c.get_double("nav.scan_range", 4000.0) / 1000.0;
  p.scan_rays = static_cast<int>(c.get_int("nav.scan_rays", 181));
  p.unknown_is_obstacle = c.get_bool("nav.unknown_is_obstacle", false);
  p.timeout_s = c.get_double("nav.timeout", 120.0);
  const std::string mode = c.get_string("nav.mode", "sim");
  if (mode != "sim" && mode != "robot")
    throw tiltmap::ConfigError(
        "nav.mode must be \"sim\" (MRPT's simulator) or \"robot\" (NAV_CMD_VEL out, odometry "
        "on ROBOT_POSE in), got \"" +
        mode + "\"");
  p.simulate = mode == "sim";
  if (!(p.robot_radius_m > 0 && p.max_speed_m_s > 0 && p.sim_dt_s > 0 && p.scan_range_m > 0 && p.scan_rays >= 3))
    throw tiltmap::ConfigError("nav: radius, speed, sim_dt, scan range must be positive and scan_rays >= 3");
  return p;
}

// The directory of the --config file, where a relative nav.reactive_ini is looked for after the
// working directory ("" without one).
std::string config_dir(int argc, char** argv) {
  for (int k = 1; k + 1 < argc; ++k)
    if (std::string(argv[k]) == "--config") return std::filesystem::path(argv[k + 1]).parent_path().string();
  return "";
}

}  // namespace

int main(int argc, char** argv) {
  try {
    tiltmap::Config config = tiltmap::Config::from_args(argc, argv);
    tn::NavParams params = params_from(config);
    const std::string ini_name = config.get_string("nav.reactive_ini", "holonomic.ini");
    tiltmap::Service svc("nav", config);
    NavService nav(svc, params);
    svc.subscribe_checked(config.get_string("nav.grid_channel", "NAV_GRID"), &NavService::on_grid, &nav);
    svc.subscribe_checked(config.get_string("nav.pose_channel", "ROBOT_POSE"), &NavService::on_pose, &nav);
    svc.subscribe_checked(config.get_string("nav.goal_channel", "NAV_GOAL"), &NavService::on_goal, &nav);
    if (!svc.end_startup()) return 0;  // --help
    nav.start(tn::read_reactive_ini(tn::resolve_ini(ini_name, {config_dir(argc, argv), tn::shipped_ini_dir()})));
    svc.heartbeat().set_state("ready");
    return svc.run([&](int64_t now) { nav.tick(now); }, 20);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "nav: %s\n", e.what());
    return 1;
  }
}
