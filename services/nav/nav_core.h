// MRPT's own navigation on our grid: PlannerSimple2D for the global path and
// CReactiveNavigationSystem driving the robot, configured by an .ini file in MRPT's own format
// (its PTGs, holonomic method, motion decider and robot shape).  The robot is either one of MRPT's
// simulators (CVehicleSimul_Holo or CVehicleSimul_DiffDriven, chosen by the PTG family the .ini
// names) or a real robot behind set_odometry()/command(): its obstacle sensor is
// COccupancyGridMap2D::laserScanSimulator on the same grid, so the reactive layer sees table tops
// and drops as walls.  Nothing of MRPT re-implemented; no LCM here.
#pragma once
#include <mrpt/kinematics/CVehicleSimulVirtualBase.h>
#include <mrpt/maps/COccupancyGridMap2D.h>
#include <mrpt/math/TPoint2D.h>
#include <mrpt/math/TPose2D.h>
#include <mrpt/math/TTwist2D.h>
#include <mrpt/nav/reactive/CReactiveNavigationSystem.h>

#include <deque>
#include <memory>
#include <string>
#include <vector>

namespace tiltmap::nav {

struct NavParams {
  // Radius and speeds: fill what the .ini leaves out (the .ini wins); after the GridNavigator is
  // built, params() holds the values in force.
  double robot_radius_m = 0.20;    // footprint radius for the planner (and the PTGs' shape)
  double max_speed_m_s = 0.6;      // linear speed limit
  double max_turn_deg_s = 90.0;    // angular speed limit
  double planner_step_m = 0.25;    // PlannerSimple2D::minStepInReturnedPath
  double goal_tolerance_m = 0.15;  // the goal counts as reached within this distance
  double waypoint_tolerance_m = 0.30;
  double sim_dt_s = 0.05;            // simulation step (also the reactive period)
  double scan_range_m = 4.0;         // the virtual laser's maximum range
  int scan_rays = 181;               // over 360 degrees
  bool unknown_is_obstacle = false;  // whether the virtual laser and the planner stop at unknown cells
  double timeout_s = 120.0;          // navigation seconds (simulated, or wall in robot mode) before giving up
  bool simulate = true;              // false: a real robot (set_odometry in, command() out), no simulator
};

enum class NavState { kIdle, kNavigating, kReached, kFailed };
const char* state_name(NavState s);

enum class Kinematics { kHolonomic, kDiffDrive };
const char* kinematics_name(Kinematics k);

struct PlannedPath {
  bool found = false;
  std::vector<mrpt::math::TPoint2D> points;  // start first, goal last
  double length_m = 0;
};

// A reactive navigator's configuration as read from disk: the text and the file it came from.
struct ReactiveIni {
  std::string path;  // as opened, for messages
  std::string text;
};
// Reads `path` and checks that every line is an ini line (a [section], key = value, a comment, an
// @define or the continuation of a line ending in '\'); throws std::runtime_error naming the file
// (and the line) otherwise.
ReactiveIni read_reactive_ini(const std::string& path);
// Where a relative .ini name is looked for after the working directory: the shipped examples.
std::string shipped_ini_dir();
// `name` as a path to an existing file: as given (absolute, or from the working directory), else
// in each of `dirs` in turn; throws std::runtime_error naming every place it looked.
std::string resolve_ini(const std::string& name, const std::vector<std::string>& dirs);

class GridNavigator {
 public:
  // Throws std::runtime_error, the message starting with ini.path, when MRPT refuses the .ini or
  // it names PTGs of both families (a robot is holonomic or differential-drive, not both).
  GridNavigator(const NavParams& params, const ReactiveIni& ini);
  ~GridNavigator();

  const NavParams& params() const { return params_; }  // the values in force (.ini, then toml)
  Kinematics kinematics() const { return kinematics_; }
  // One line a value: what the .ini set and what the toml filled in, for the log.
  const std::vector<std::string>& config_notes() const { return notes_; }

  void set_grid(const mrpt::maps::COccupancyGridMap2D& grid);
  bool has_grid() const { return has_grid_; }
  const mrpt::maps::COccupancyGridMap2D& grid() const { return grid_; }

  // Simulation: teleports the simulated robot (idle only).  Robot mode: the odometry.
  void set_pose(const mrpt::math::TPose2D& pose);
  // Robot mode: the odometry's pose (world) and velocity (robot frame: vx, vy, omega).
  void set_odometry(const mrpt::math::TPose2D& pose, const mrpt::math::TTwist2D& vel_robot);
  mrpt::math::TPose2D pose() const;
  mrpt::math::TTwist2D velocity() const;  // world frame
  // The velocity the navigator commands now, robot frame (vx, vy, omega); zero when idle, reached,
  // or after hold().
  mrpt::math::TTwist2D command() const { return command_; }
  // Robot mode: zero the command (the odometry went quiet); step() commands again.
  void hold() { command_ = {0, 0, 0}; }
  // Robot mode: the navigation was paused this long; its timeout does not count it.
  void paused_for(double s) { started_s_ += s; }
  double sim_time() const;  // the navigation's clock: simulated, or wall in robot mode

  // MRPT PlannerSimple2D from the robot's pose to `goal` on the grid.
  PlannedPath plan(const mrpt::math::TPoint2D& goal) const;
  // Plans and hands the path to the reactive navigator as waypoints; false when no path.
  bool navigate_to(const mrpt::math::TPoint2D& goal, PlannedPath* path_out = nullptr);
  // One reactive step; in simulation plus dt of simulated motion.
  NavState step();
  NavState state() const { return state_; }
  // The obstacle points the reactive navigator senses now (robot frame), for tests and tools.
  std::vector<mrpt::math::TPoint2D> sense() const;
  const std::string& last_error() const { return error_; }

 private:
  template <class Base, class Sim>
  class SimRobot;   // MRPT's simulator interface + the virtual laser
  class RealRobot;  // odometry in, command out
  void sense_at(const mrpt::math::TPose2D& pose, mrpt::maps::CSimplePointsMap& obstacles) const;
  void stop_command(const mrpt::kinematics::CVehicleVelCmd& cmd);

  NavParams params_;
  Kinematics kinematics_ = Kinematics::kHolonomic;
  std::vector<std::string> notes_;
  std::string cache_dir_;  // private directory for MRPT's PTG collision-grid cache
  mrpt::maps::COccupancyGridMap2D grid_;
  mrpt::maps::COccupancyGridMap2D sensor_grid_;  // what the virtual laser ray-casts (unknown -> free)
  bool has_grid_ = false;
  std::unique_ptr<mrpt::kinematics::CVehicleSimulVirtualBase> sim_;  // null in robot mode
  mrpt::math::TPose2D odom_pose_{0, 0, 0};
  mrpt::math::TTwist2D odom_vel_{0, 0, 0};  // robot frame
  mrpt::math::TTwist2D command_{0, 0, 0};   // robot frame
  std::unique_ptr<mrpt::nav::CRobot2NavInterface> robot_;
  std::unique_ptr<mrpt::nav::CReactiveNavigationSystem> reactive_;
  NavState state_ = NavState::kIdle;
  mrpt::math::TPoint2D goal_{0, 0};
  double started_s_ = 0;
  std::string error_;
};

}  // namespace tiltmap::nav
