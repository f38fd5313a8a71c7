// MRPT's own navigation on our grid: PlannerSimple2D for the global path and
// CReactiveNavigationSystem (a holonomic PTG + a holonomic method) driving a simulated holonomic
// robot whose obstacle sensor is COccupancyGridMap2D::laserScanSimulator on the same grid, so the
// reactive layer sees table tops and drops as walls.  Nothing of MRPT re-implemented; no LCM here.
#pragma once
#include <deque>
#include <memory>
#include <string>
#include <vector>

#include <mrpt/kinematics/CVehicleSimul_Holo.h>
#include <mrpt/maps/COccupancyGridMap2D.h>
#include <mrpt/math/TPoint2D.h>
#include <mrpt/math/TPose2D.h>
#include <mrpt/nav/reactive/CReactiveNavigationSystem.h>

namespace tiltmap::nav {

struct NavParams {
  double robot_radius_m = 0.20;      // footprint radius for the planner and the PTG
  double max_speed_m_s = 0.6;        // linear speed limit
  double max_turn_deg_s = 90.0;      // angular speed limit
  double planner_step_m = 0.25;      // PlannerSimple2D::minStepInReturnedPath
  double goal_tolerance_m = 0.15;    // the goal counts as reached within this distance
  double waypoint_tolerance_m = 0.30;
  double sim_dt_s = 0.05;            // simulation step (also the reactive period)
  double scan_range_m = 4.0;         // the virtual laser's maximum range
  int scan_rays = 181;               // over 360 degrees
  bool unknown_is_obstacle = false;  // whether the virtual laser and the planner stop at unknown cells
  double timeout_s = 120.0;          // simulated seconds before a navigation is given up
};

enum class NavState { kIdle, kNavigating, kReached, kFailed };
const char* state_name(NavState s);

struct PlannedPath {
  bool found = false;
  std::vector<mrpt::math::TPoint2D> points;  // start first, goal last
  double length_m = 0;
};

class GridNavigator {
 public:
  explicit GridNavigator(const NavParams& params);
  ~GridNavigator();

  void set_grid(const mrpt::maps::COccupancyGridMap2D& grid);
  bool has_grid() const { return has_grid_; }
  const mrpt::maps::COccupancyGridMap2D& grid() const { return grid_; }

  void set_pose(const mrpt::math::TPose2D& pose);  // teleports the simulated robot (idle only)
  mrpt::math::TPose2D pose() const;
  mrpt::math::TTwist2D velocity() const;  // world frame
  double sim_time() const;

  // MRPT PlannerSimple2D from the simulated pose to `goal` on the grid.
  PlannedPath plan(const mrpt::math::TPoint2D& goal) const;
  // Plans and hands the path to the reactive navigator as waypoints; false when no path.
  bool navigate_to(const mrpt::math::TPoint2D& goal, PlannedPath* path_out = nullptr);
  // One reactive step plus dt of simulated motion.
  NavState step();
  NavState state() const { return state_; }
  // The obstacle points the reactive navigator senses now (robot frame), for tests and tools.
  std::vector<mrpt::math::TPoint2D> sense() const;
  const std::string& last_error() const { return error_; }

 private:
  class Robot;  // CRobot2NavInterfaceForSimulator_Holo + the virtual laser on the grid
  NavParams params_;
  mrpt::maps::COccupancyGridMap2D grid_;
  mrpt::maps::COccupancyGridMap2D sensor_grid_;  // what the virtual laser ray-casts (unknown -> free)
  bool has_grid_ = false;
  mrpt::kinematics::CVehicleSimul_Holo sim_;
  std::unique_ptr<Robot> robot_;
  std::unique_ptr<mrpt::nav::CReactiveNavigationSystem> reactive_;
  NavState state_ = NavState::kIdle;
  mrpt::math::TPoint2D goal_{0, 0};
  double started_s_ = 0;
  std::string error_;
};

// The reactive navigator's configuration (MRPT's ini format) for these parameters.
std::string reactive_config_ini(const NavParams& p);

}  // namespace tiltmap::nav
