// tiltmap-nav: MRPT's navigation on the bus.  NAV_GRID (our grid, as MRPT's
// COccupancyGridMap2D), ROBOT_POSE and NAV_GOAL in; NAV_PATH (PlannerSimple2D), the reactive
// navigator's commanded velocities (NAV_CMD_VEL) and the simulated robot's pose (NAV_SIM_POSE) out.
#include <cmath>
#include <cstdio>
#include <string>

#include <tiltmap_lcm/nav_grid_t.hpp>
#include <tiltmap_lcm/nav_path_t.hpp>
#include <tiltmap_lcm/pose2d_t.hpp>

#include "nav_core.h"
#include "nav_grid_codec.h"
#include "tiltmap/config.h"
#include "tiltmap/service.h"

namespace tn = tiltmap::nav;

namespace {

bool finite_pose(const tiltmap_lcm::pose2d_t& p) {
  return std::isfinite(p.x) && std::isfinite(p.y) && std::isfinite(p.theta) && std::fabs(p.x) < 1e5 &&
         std::fabs(p.y) < 1e5;
}

class NavService {
 public:
  NavService(tiltmap::Service& svc, const tn::NavParams& p)
      : svc_(svc), params_(p), nav_(p),
        path_channel_(svc.config().get_string("nav.path_channel", "NAV_PATH")),
        cmd_channel_(svc.config().get_string("nav.cmd_channel", "NAV_CMD_VEL")),
        sim_pose_channel_(svc.config().get_string("nav.sim_pose_channel", "NAV_SIM_POSE")),
        realtime_factor_(svc.config().get_double("nav.realtime_factor", 1.0)),
        max_steps_per_tick_(static_cast<int>(svc.config().get_int("nav.max_steps_per_tick", 40))) {
    const auto& c = svc.config();
    nav_.set_pose({c.get_double("robot_pos_x", 0.0) / 1000.0, c.get_double("robot_pos_y", 0.0) / 1000.0,
                   c.get_double("robot_angle", 0.0) * M_PI / 180.0});
  }

  void on_grid(const lcm::ReceiveBuffer*, const std::string&, const tiltmap_lcm::nav_grid_t* m) {
    svc_.heartbeat().count("grids_in");
    try {
      auto d = tiltmap::projection2d::decode_nav_grid_message(*m);
      nav_.set_grid(d.occupancy);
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
    if (nav_.state() != tn::NavState::kNavigating) nav_.set_pose({m->x, m->y, m->theta});
  }

  void on_goal(const lcm::ReceiveBuffer*, const std::string&, const tiltmap_lcm::pose2d_t* m) {
    if (!finite_pose(*m)) {
      svc_.reject("rejected_goal", "NAV_GOAL with a non-finite or absurd pose");
      return;
    }
    svc_.heartbeat().count("goals_in");
    tiltmap_lcm::nav_path_t out{};
    const auto start = nav_.pose();
    out.utime = m->utime;
    out.grid_utime = grid_utime_;
    out.start_x = start.x;
    out.start_y = start.y;
    out.goal_x = m->x;
    out.goal_y = m->y;
    out.robot_radius_m = static_cast<float>(params_.robot_radius_m);
    if (!nav_.has_grid()) {
      svc_.reject("goal_without_grid", "NAV_GOAL before any NAV_GRID: no path");
    } else {
      tn::PlannedPath path;
      try {
        nav_.navigate_to({m->x, m->y}, &path);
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
    if (nav_.state() != tn::NavState::kNavigating) return;
    int steps = max_steps_per_tick_;
    if (realtime_factor_ > 0) {  // simulated time follows the wall clock, scaled
      if (last_wall_ == 0) last_wall_ = now_utime;
      budget_s_ += (now_utime - last_wall_) * 1e-6 * realtime_factor_;
      last_wall_ = now_utime;
      steps = std::min(max_steps_per_tick_, static_cast<int>(budget_s_ / params_.sim_dt_s));
      budget_s_ -= steps * params_.sim_dt_s;
    }
    for (int i = 0; i < steps && nav_.state() == tn::NavState::kNavigating; ++i) {
      nav_.step();
      publish_motion(now_utime);
    }
    svc_.heartbeat().set_detail(std::string("nav ") + tn::state_name(nav_.state()) +
                                (nav_.last_error().empty() ? "" : ": " + nav_.last_error()));
    if (nav_.state() == tn::NavState::kReached) {
      svc_.heartbeat().count("goals_reached");
      for (int i = 0; i < 20; ++i) {  // the stop command takes effect: the last pose published is at rest
        nav_.step();
        publish_motion(now_utime);
        const auto v = nav_.velocity();
        if (std::hypot(v.vx, v.vy) < 0.01 && std::fabs(v.omega) < 0.01) break;
      }
    }
    if (nav_.state() == tn::NavState::kFailed) {
      svc_.heartbeat().count("goals_failed");
      tiltmap::log_warn("navigation failed: " + nav_.last_error());
    }
  }

 private:
  void publish_motion(int64_t now_utime) {
    const auto p = nav_.pose();
    const auto v = nav_.velocity();
    tiltmap_lcm::pose2d_t pose{};
    pose.utime = now_utime;
    pose.x = p.x;
    pose.y = p.y;
    pose.theta = p.phi;
    // Velocities in the robot frame (pose2d_t's convention).
    const double c = std::cos(p.phi), s = std::sin(p.phi);
    pose.vx = c * v.vx + s * v.vy;
    pose.vy = -s * v.vx + c * v.vy;
    pose.omega = v.omega;
    svc_.lcm().publish(sim_pose_channel_, &pose);
    svc_.lcm().publish(cmd_channel_, &pose);
    svc_.heartbeat().count("sim_steps");
  }

  tiltmap::Service& svc_;
  tn::NavParams params_;
  tn::GridNavigator nav_;
  std::string path_channel_, cmd_channel_, sim_pose_channel_;
  double realtime_factor_;
  int max_steps_per_tick_;
  int64_t grid_utime_ = 0, last_wall_ = 0;
  double budget_s_ = 0;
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
  if (!(p.robot_radius_m > 0 && p.max_speed_m_s > 0 && p.sim_dt_s > 0 && p.scan_range_m > 0 && p.scan_rays >= 3))
    throw tiltmap::ConfigError("nav: radius, speed, sim_dt, scan range must be positive and scan_rays >= 3");
  return p;
}

}  // namespace

int main(int argc, char** argv) {
  try {
    tiltmap::Config config = tiltmap::Config::from_args(argc, argv);
    tn::NavParams params = params_from(config);
    tiltmap::Service svc("nav", config);
    NavService nav(svc, params);
    svc.subscribe_checked(config.get_string("nav.grid_channel", "NAV_GRID"), &NavService::on_grid, &nav);
    svc.subscribe_checked(config.get_string("nav.pose_channel", "ROBOT_POSE"), &NavService::on_pose, &nav);
    svc.subscribe_checked(config.get_string("nav.goal_channel", "NAV_GOAL"), &NavService::on_goal, &nav);
    svc.heartbeat().set_state("ready");
    return svc.run([&](int64_t now) { nav.tick(now); }, 20);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "nav: %s\n", e.what());
    return 1;
  }
}
