#include "nav_core.h"

#include <mrpt/config/CConfigFileMemory.h>
#include <mrpt/core/Clock.h>
#include <mrpt/kinematics/CVehicleSimul_DiffDriven.h>
#include <mrpt/kinematics/CVehicleSimul_Holo.h>
#include <mrpt/kinematics/CVehicleVelCmd_DiffDriven.h>
#include <mrpt/kinematics/CVehicleVelCmd_Holo.h>
#include <mrpt/maps/CSimplePointsMap.h>
#include <mrpt/nav/planners/PlannerSimple2D.h>
#include <mrpt/nav/reactive/CRobot2NavInterfaceForSimulator.h>
#include <mrpt/nav/reactive/TWaypoint.h>
#include <mrpt/obs/CObservation2DRangeScan.h>
#include <mrpt/poses/CPose2D.h>
#include <mrpt/system/datetime.h>

#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <stdexcept>

#ifndef TILTMAP_NAV_INI_DIR
#define TILTMAP_NAV_INI_DIR "."
#endif

namespace tiltmap::nav {

const char* state_name(NavState s) {
  switch (s) {
    case NavState::kIdle:
      return "idle";
    case NavState::kNavigating:
      return "navigating";
    case NavState::kReached:
      return "reached";
    case NavState::kFailed:
      return "failed";
  }
  return "?";
}

const char* kinematics_name(Kinematics k) { return k == Kinematics::kDiffDrive ? "differential drive" : "holonomic"; }

// ---------------------------------------------------------------------------- the .ini on disk

std::string shipped_ini_dir() { return TILTMAP_NAV_INI_DIR; }

std::string resolve_ini(const std::string& name, const std::vector<std::string>& dirs) {
  namespace fs = std::filesystem;
  if (name.empty()) throw std::runtime_error("nav.reactive_ini is empty: it names MRPT's .ini for the navigator");
  std::vector<std::string> tried{name};
  std::error_code ec;
  if (fs::is_regular_file(name, ec)) return name;
  if (fs::path(name).is_relative()) {
    for (const auto& d : dirs) {
      if (d.empty()) continue;
      const std::string p = (fs::path(d) / name).string();
      if (fs::is_regular_file(p, ec)) return p;
      tried.push_back(p);
    }
  }
  std::string msg = "nav.reactive_ini: no such file " + name + " (looked for ";
  for (size_t i = 0; i < tried.size(); ++i) msg += (i ? ", " : "") + tried[i];
  throw std::runtime_error(msg + ")");
}

ReactiveIni read_reactive_ini(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw std::runtime_error(path + ": cannot read the navigator's .ini: " + std::strerror(errno));
  std::stringstream buf;
  buf << in.rdbuf();
  ReactiveIni ini{path, buf.str()};
  // MRPT's ini reader skips what it does not understand; a stray line is more likely a mistake
  // (a file that is not an .ini at all, a key without '=') than something to ignore.
  std::istringstream lines(ini.text);
  std::string line;
  bool continued = false;
  int n = 0;
  while (std::getline(lines, line)) {
    ++n;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    const auto first = line.find_first_not_of(" \t");
    const bool was_continued = continued;
    continued = !line.empty() && line.back() == '\\';
    if (first == std::string::npos || was_continued) continue;
    const char c = line[first];
    if (c == '#' || c == ';' || line.compare(first, 2, "//") == 0 || line.compare(first, 7, "@define") == 0) continue;
    if (c == '[' && line.find(']', first) != std::string::npos) continue;
    const auto eq = line.find('=');
    if (eq != std::string::npos && eq > first) continue;
    throw std::runtime_error(path + ":" + std::to_string(n) +
                             ": not an ini line ([section], key = value, # comment): " + line.substr(first, 80));
  }
  if (ini.text.find("[CReactiveNavigationSystem]") == std::string::npos)
    throw std::runtime_error(path +
                             ": no [CReactiveNavigationSystem] section (PTG_COUNT, PTG0_Type, ...): "
                             "not a configuration for MRPT's CReactiveNavigationSystem");
  return ini;
}

namespace {

// MRPT's exceptions carry the source location and a call stack; the message proper is what a
// user needs.
std::string mrpt_message(const std::string& what) {
  std::istringstream in(what);
  std::string line, best;
  while (std::getline(in, line)) {
    const auto first = line.find_first_not_of(" \t");
    if (first == std::string::npos) continue;
    line = line.substr(first);
    if (line.rfind("Message:", 0) == 0) return line.substr(line.find_first_not_of(" ", 8));
    if (line.rfind("==", 0) == 0 || line.rfind("[", 0) == 0 || line.find("Call stack") != std::string::npos) continue;
    if (best.empty()) best = line;
  }
  return best.empty() ? what : best;
}

std::string fmt(double v) {
  char b[32];
  std::snprintf(b, sizeof b, "%.4g", v);
  return b;
}

constexpr const char* kNav = "CReactiveNavigationSystem";
constexpr const char* kPtgBased = "CAbstractPTGBasedReactive";

// MRPT's navigator reads mrpt::Clock for its timing; in simulation it runs on the simulation's
// time instead, so a navigation is deterministic and runs as fast as the CPU allows.
constexpr double kSimEpoch = 1.0e9;  // s, an arbitrary fixed origin
void set_clock(double sim_time_s) {
  mrpt::Clock::setActiveClock(mrpt::Clock::Simulated);
  mrpt::Clock::setSimulatedTime(mrpt::Clock::fromDouble(kSimEpoch + sim_time_s));
}

// A holonomic command as a twist in the robot frame.  MRPT's holonomic command is a speed along
// a direction (relative to the heading) and a turn rate with which the robot aligns itself with
// that direction (as CVehicleSimul_Holo does); the turn stops once aligned.
mrpt::math::TTwist2D holo_twist(const mrpt::kinematics::CVehicleVelCmd_Holo& c, double dt) {
  const double dir = mrpt::math::wrapToPi(c.dir_local);
  double w = 0;
  if (std::fabs(dir) > 1e-3) w = std::copysign(std::min(std::fabs(c.rot_speed), std::fabs(dir) / dt), dir);
  return {c.vel * std::cos(dir), c.vel * std::sin(dir), w};
}

// MRPT's navigation events, which no robot here acts on.
template <class Base>
class WithoutEvents : public Base {
 public:
  using Base::Base;
  void sendNavigationEndEvent() override {}
  void sendNavigationStartEvent() override {}
  void sendNavigationEndDueToErrorEvent() override {}
  void sendWaySeemsBlockedEvent() override {}
};

}  // namespace

// ---------------------------------------------------------------------------- the robots

// The simulated robot as MRPT's navigator sees it: MRPT's own simulator interface, plus
// senseObstacles() = a 360° virtual laser ray-cast in our grid by MRPT's laserScanSimulator.
template <class Base, class Sim>
class GridNavigator::SimRobot : public WithoutEvents<Base> {
 public:
  SimRobot(Sim& sim, const GridNavigator& owner) : WithoutEvents<Base>(sim), sim_(sim), owner_(owner) {}

  bool senseObstacles(mrpt::maps::CSimplePointsMap& obstacles, mrpt::system::TTimeStamp& timestamp) override {
    timestamp = mrpt::system::now();
    owner_.sense_at(sim_.getCurrentGTPose(), obstacles);
    return true;
  }

 private:
  Sim& sim_;
  const GridNavigator& owner_;
};

// A real robot: the pose and velocity are the last odometry, a command is kept for the caller
// to send (GridNavigator::command()), the obstacles are the virtual laser at the odometry's pose.
class GridNavigator::RealRobot : public WithoutEvents<mrpt::nav::CRobot2NavInterface> {
 public:
  explicit RealRobot(GridNavigator& owner) : owner_(owner) {}

  bool getCurrentPoseAndSpeeds(mrpt::math::TPose2D& pose, mrpt::math::TTwist2D& vel_global,
                               mrpt::system::TTimeStamp& timestamp, mrpt::math::TPose2D& odometry,
                               std::string& frame_id) override {
    pose = owner_.odom_pose_;
    vel_global = owner_.velocity();
    timestamp = mrpt::system::now();
    odometry = pose;
    frame_id = "map";
    return true;
  }
  bool changeSpeeds(const mrpt::kinematics::CVehicleVelCmd& cmd) override {
    if (const auto* d = dynamic_cast<const mrpt::kinematics::CVehicleVelCmd_DiffDriven*>(&cmd)) {
      owner_.command_ = {d->lin_vel, 0, d->ang_vel};
    } else if (const auto* h = dynamic_cast<const mrpt::kinematics::CVehicleVelCmd_Holo*>(&cmd)) {
      owner_.command_ = holo_twist(*h, owner_.params_.sim_dt_s);
    } else {
      owner_.command_ = {0, 0, 0};
      return false;
    }
    return true;
  }
  bool stop(bool) override {
    owner_.command_ = {0, 0, 0};
    return true;
  }
  mrpt::kinematics::CVehicleVelCmd::Ptr getEmergencyStopCmd() override { return getStopCmd(); }
  mrpt::kinematics::CVehicleVelCmd::Ptr getStopCmd() override {
    if (owner_.kinematics_ == Kinematics::kDiffDrive)
      return std::make_shared<mrpt::kinematics::CVehicleVelCmd_DiffDriven>();
    return std::make_shared<mrpt::kinematics::CVehicleVelCmd_Holo>(0.0, 0.0, 0.1, 0.0);
  }
  bool senseObstacles(mrpt::maps::CSimplePointsMap& obstacles, mrpt::system::TTimeStamp& timestamp) override {
    timestamp = mrpt::system::now();
    owner_.sense_at(owner_.odom_pose_, obstacles);
    return true;
  }

 private:
  GridNavigator& owner_;
};

void GridNavigator::sense_at(const mrpt::math::TPose2D& pose, mrpt::maps::CSimplePointsMap& obstacles) const {
  obstacles.clear();
  if (!has_grid_) return;
  mrpt::obs::CObservation2DRangeScan scan;
  scan.aperture = static_cast<float>(2 * M_PI);
  scan.maxRange = static_cast<float>(params_.scan_range_m);
  scan.rightToLeft = true;
  scan.sensorPose = mrpt::poses::CPose3D();
  // MRPT's own threshold (0.6 of free probability): obstacles (0) stop a ray; unknown cells are
  // already free in the sensor's copy of the grid unless unknown_is_obstacle.
  sensor_grid_.laserScanSimulator(scan, mrpt::poses::CPose2D(pose), 0.6f, static_cast<size_t>(params_.scan_rays));
  for (size_t i = 0; i < scan.getScanSize(); ++i) {
    // MRPT marks a ray that crossed an unknown cell before its hit as invalid; the hit is real
    // all the same (unknown cells are passable here unless unknown_is_obstacle), so only the
    // range says whether something was hit.
    const double a = -M_PI + 2 * M_PI * static_cast<double>(i) / static_cast<double>(scan.getScanSize() - 1);
    const double r = scan.getScanRange(i);
    if (r >= scan.maxRange * 0.999) continue;  // nothing within range along this ray
    obstacles.insertPoint(static_cast<float>(r * std::cos(a)), static_cast<float>(r * std::sin(a)), 0.0f);
  }
}

// ---------------------------------------------------------------------------- the navigator

GridNavigator::GridNavigator(const NavParams& params, const ReactiveIni& ini) : params_(params) {
  const std::string& who = ini.path;
  mrpt::config::CConfigFileMemory cfg;
  try {
    cfg.setContent(ini.text);  // expands @define / ${...}
  } catch (const std::exception& e) {
    throw std::runtime_error(who + ": " + mrpt_message(e.what()));
  }
  // The robot's family from the PTGs the .ini names: each PTG family drives one kind of vehicle.
  const int n_ptg = cfg.read_int(kNav, "PTG_COUNT", 0, false);
  if (n_ptg < 1) throw std::runtime_error(who + ": [CReactiveNavigationSystem] PTG_COUNT must be at least 1");
  bool holo = false, diff = false;
  for (int i = 0; i < n_ptg; ++i) {
    const std::string key = "PTG" + std::to_string(i) + "_Type";
    const std::string type = cfg.read_string(kNav, key, "", false);
    if (type.rfind("CPTG_DiffDrive_", 0) == 0)
      diff = true;
    else if (type.rfind("CPTG_Holo_", 0) == 0)
      holo = true;
    else
      throw std::runtime_error(who + ": [CReactiveNavigationSystem] " + key + " = '" + type +
                               "': not a PTG this navigator can drive (CPTG_Holo_Blend, CPTG_DiffDrive_C, "
                               "CPTG_DiffDrive_alpha, CPTG_DiffDrive_CC, CPTG_DiffDrive_CCS, CPTG_DiffDrive_CS)");
  }
  if (holo && diff)
    throw std::runtime_error(who +
                             ": PTGs of both families (CPTG_Holo_* and CPTG_DiffDrive_*): a robot is "
                             "holonomic or differential-drive, not both");
  kinematics_ = diff ? Kinematics::kDiffDrive : Kinematics::kHolonomic;

  // What the .ini leaves out, the toml's values fill in; what it says, wins.
  auto fill = [&](const char* section, const std::string& key, const std::string& value, const char* from) {
    if (cfg.keyExists(section, key)) {
      notes_.push_back(std::string("[") + section + "] " + key + " = " + cfg.read_string(section, key, "") + " (from " +
                       who + ")");
    } else {
      cfg.write(section, key, value);
      notes_.push_back(std::string("[") + section + "] " + key + " = " + value + " (from " + from + ")");
    }
  };
  fill(kPtgBased, "robotMax_V_mps", fmt(params_.max_speed_m_s), "nav.max_speed");
  fill(kPtgBased, "robotMax_W_degps", fmt(params_.max_turn_deg_s), "nav.max_turn");
  fill(kPtgBased, "ref_distance", fmt(params_.scan_range_m), "nav.scan_range");
  for (int i = 0; i < n_ptg; ++i) {
    const std::string p = "PTG" + std::to_string(i) + "_";
    fill(kNav, p + "v_max_mps", fmt(params_.max_speed_m_s), "nav.max_speed");
    fill(kNav, p + "w_max_dps", fmt(params_.max_turn_deg_s), "nav.max_turn");
    fill(kNav, p + "refDistance", fmt(params_.scan_range_m), "nav.scan_range");
  }
  // The robot's shape: a circle (holonomic PTGs) and a polygon (differential-drive PTGs).  Each
  // left out is made from the other, or from nav.robot_radius when both are.
  std::vector<double> xs, ys;
  cfg.read_vector(kNav, "RobotModel_shape2D_xs", std::vector<double>(), xs, false);
  cfg.read_vector(kNav, "RobotModel_shape2D_ys", std::vector<double>(), ys, false);
  if (xs.size() != ys.size() || (!xs.empty() && xs.size() < 3))
    throw std::runtime_error(who +
                             ": RobotModel_shape2D_xs and _ys must be two lists of the same length, "
                             "at least 3 vertices");
  double polygon_r = 0;
  for (size_t i = 0; i < xs.size(); ++i) polygon_r = std::max(polygon_r, std::hypot(xs[i], ys[i]));
  const double circle_r = cfg.read_double(kNav, "RobotModel_circular_shape_radius", 0.0, false);
  if (circle_r < 0) throw std::runtime_error(who + ": RobotModel_circular_shape_radius must not be negative");
  const char* radius_from = circle_r > 0  ? "RobotModel_circular_shape_radius"
                            : !xs.empty() ? "RobotModel_shape2D"
                                          : "nav.robot_radius";
  // The planner grows obstacles by one radius: the circle, else the polygon's farthest vertex.
  params_.robot_radius_m = circle_r > 0 ? circle_r : polygon_r > 0 ? polygon_r : params_.robot_radius_m;
  if (circle_r <= 0) cfg.write(kNav, "RobotModel_circular_shape_radius", fmt(params_.robot_radius_m));
  if (xs.empty()) {  // a regular octagon around the circle
    std::string sx, sy;
    const double rv = params_.robot_radius_m / std::cos(M_PI / 8);
    for (int k = 0; k < 8; ++k) {
      sx += fmt(rv * std::cos(M_PI / 8 + k * M_PI / 4)) + " ";
      sy += fmt(rv * std::sin(M_PI / 8 + k * M_PI / 4)) + " ";
    }
    cfg.write(kNav, "RobotModel_shape2D_xs", sx);
    cfg.write(kNav, "RobotModel_shape2D_ys", sy);
  }
  notes_.push_back(
      "robot radius for the planner " + fmt(params_.robot_radius_m) + " m (from " +
      (std::string(radius_from) == "nav.robot_radius" ? std::string("nav.robot_radius") : who + " " + radius_from) +
      ")");
  params_.max_speed_m_s = cfg.read_double(kPtgBased, "robotMax_V_mps", params_.max_speed_m_s, false);
  params_.max_turn_deg_s = cfg.read_double(kPtgBased, "robotMax_W_degps", params_.max_turn_deg_s, false);
  if (!(params_.robot_radius_m > 0 && params_.max_speed_m_s > 0 && params_.max_turn_deg_s > 0))
    throw std::runtime_error(who + ": the robot's radius and speeds must be positive");

  // The PTGs' collision grids are cached on disk by MRPT; a private directory per navigator so
  // that concurrent processes never read each other's half-written files.
  {
    std::string tmpl = (std::filesystem::temp_directory_path() / "tiltmap-nav-ptg-XXXXXX").string();
    if (mkdtemp(tmpl.data())) cache_dir_ = tmpl;
  }

  if (params_.simulate) {
    set_clock(0.0);
    if (kinematics_ == Kinematics::kDiffDrive) {
      auto sim = std::make_unique<mrpt::kinematics::CVehicleSimul_DiffDriven>();
      robot_ = std::make_unique<
          SimRobot<mrpt::nav::CRobot2NavInterfaceForSimulator_DiffDriven, mrpt::kinematics::CVehicleSimul_DiffDriven>>(
          *sim, *this);
      sim_ = std::move(sim);
    } else {
      auto sim = std::make_unique<mrpt::kinematics::CVehicleSimul_Holo>();
      robot_ = std::make_unique<
          SimRobot<mrpt::nav::CRobot2NavInterfaceForSimulator_Holo, mrpt::kinematics::CVehicleSimul_Holo>>(*sim, *this);
      sim_ = std::move(sim);
    }
  } else {
    mrpt::Clock::setActiveClock(mrpt::Clock::Realtime);
    robot_ = std::make_unique<RealRobot>(*this);
  }
  robot_->setMinLoggingLevel(mrpt::system::LVL_ERROR);
  reactive_ = std::make_unique<mrpt::nav::CReactiveNavigationSystem>(*robot_, false, false);
  reactive_->setMinLoggingLevel(mrpt::system::LVL_ERROR);
  try {
    reactive_->loadConfigFile(cfg);
    if (!cache_dir_.empty()) reactive_->params_abstract_ptg_navigator.ptg_cache_files_directory = cache_dir_;
    reactive_->initialize();
  } catch (const std::exception& e) {
    std::error_code ec;  // no destructor runs for a constructor that throws
    if (!cache_dir_.empty()) std::filesystem::remove_all(cache_dir_, ec);
    throw std::runtime_error(who + ": MRPT's CReactiveNavigationSystem refused it: " + mrpt_message(e.what()));
  }
}

GridNavigator::~GridNavigator() {
  reactive_.reset();
  if (!cache_dir_.empty()) {
    std::error_code ec;
    std::filesystem::remove_all(cache_dir_, ec);
  }
}

std::vector<mrpt::math::TPoint2D> GridNavigator::sense() const {
  mrpt::maps::CSimplePointsMap pts;
  sense_at(pose(), pts);
  std::vector<mrpt::math::TPoint2D> out;
  for (size_t i = 0; i < pts.size(); ++i) {
    float x, y, z;
    pts.getPoint(i, x, y, z);
    out.emplace_back(x, y);
  }
  return out;
}

void GridNavigator::set_grid(const mrpt::maps::COccupancyGridMap2D& grid) {
  grid_ = grid;
  // The virtual laser's copy: MRPT's ray simulator stops at unknown cells (and then reports no
  // range), so unknown becomes free here unless unknown cells count as obstacles.
  sensor_grid_ = grid;
  if (!params_.unknown_is_obstacle) {
    const auto free_l = mrpt::maps::COccupancyGridMap2D::p2l(1.0f);
    for (unsigned y = 0; y < sensor_grid_.getSizeY(); ++y) {
      auto* row = sensor_grid_.getRow(static_cast<int>(y));
      for (unsigned x = 0; x < sensor_grid_.getSizeX(); ++x)
        if (std::fabs(mrpt::maps::COccupancyGridMap2D::l2p(row[x]) - 0.5f) < 0.05f) row[x] = free_l;
    }
  }
  has_grid_ = true;
}

void GridNavigator::set_pose(const mrpt::math::TPose2D& pose) {
  if (sim_)
    sim_->setCurrentGTPose(pose);
  else
    set_odometry(pose, {0, 0, 0});
}

void GridNavigator::set_odometry(const mrpt::math::TPose2D& pose, const mrpt::math::TTwist2D& vel_robot) {
  odom_pose_ = pose;
  odom_vel_ = vel_robot;
}

mrpt::math::TPose2D GridNavigator::pose() const { return sim_ ? sim_->getCurrentGTPose() : odom_pose_; }

mrpt::math::TTwist2D GridNavigator::velocity() const {
  if (sim_) return sim_->getCurrentGTVel();
  const double c = std::cos(odom_pose_.phi), s = std::sin(odom_pose_.phi);
  return {c * odom_vel_.vx - s * odom_vel_.vy, s * odom_vel_.vx + c * odom_vel_.vy, odom_vel_.omega};
}

double GridNavigator::sim_time() const { return sim_ ? sim_->getTime() : mrpt::Clock::nowDouble(); }

PlannedPath GridNavigator::plan(const mrpt::math::TPoint2D& goal) const {
  PlannedPath out;
  if (!has_grid_) return out;
  mrpt::nav::PlannerSimple2D planner;
  planner.robotRadius = static_cast<float>(params_.robot_radius_m);
  planner.minStepInReturnedPath = static_cast<float>(params_.planner_step_m);
  // Cells whose free probability is at or below the threshold are obstacles to the planner.
  planner.occupancyThreshold = params_.unknown_is_obstacle ? 0.51f : 0.49f;
  std::deque<mrpt::math::TPoint2D> path;
  bool not_found = true;
  const auto start = pose();
  planner.computePath(grid_, mrpt::poses::CPose2D(start), mrpt::poses::CPose2D(goal.x, goal.y, 0), path, not_found);
  out.found = !not_found && !path.empty();
  if (!out.found) return out;
  out.points.assign(path.begin(), path.end());
  for (size_t i = 1; i < out.points.size(); ++i) out.length_m += (out.points[i] - out.points[i - 1]).norm();
  return out;
}

bool GridNavigator::navigate_to(const mrpt::math::TPoint2D& goal, PlannedPath* path_out) {
  PlannedPath path = plan(goal);
  if (path_out) *path_out = path;
  if (!path.found) {
    state_ = NavState::kFailed;
    error_ = "no path";
    return false;
  }
  mrpt::nav::TWaypointSequence wps;
  for (size_t i = 1; i < path.points.size(); ++i) {
    const bool last = i + 1 == path.points.size();
    wps.waypoints.emplace_back(path.points[i].x, path.points[i].y,
                               last ? params_.goal_tolerance_m : params_.waypoint_tolerance_m, !last);
  }
  if (wps.waypoints.empty()) wps.waypoints.emplace_back(goal.x, goal.y, params_.goal_tolerance_m, false);
  if (sim_) set_clock(sim_->getTime());
  goal_ = goal;
  started_s_ = sim_time();
  error_.clear();
  reactive_->navigateWaypoints(wps);
  state_ = NavState::kNavigating;
  return true;
}

void GridNavigator::stop_command(const mrpt::kinematics::CVehicleVelCmd& cmd) {
  if (sim_) sim_->sendVelCmd(cmd);
  command_ = {0, 0, 0};
}

NavState GridNavigator::step() {
  if (state_ != NavState::kNavigating) {
    if (sim_) {  // the simulated robot comes to rest
      sim_->simulateOneTimeStep(params_.sim_dt_s);
      set_clock(sim_->getTime());
    }
    return state_;
  }
  if (sim_) set_clock(sim_->getTime());
  try {
    reactive_->navigationStep();
  } catch (const std::exception& e) {
    state_ = NavState::kFailed;
    error_ = mrpt_message(e.what());
    stop_command(*robot_->getEmergencyStopCmd());
    return state_;
  }
  if (sim_) {
    sim_->simulateOneTimeStep(params_.sim_dt_s);
    set_clock(sim_->getTime());
    // The simulator's own velocity, in the robot frame, is what it was commanded to do.
    const auto v = sim_->getCurrentGTVel();
    const double c = std::cos(pose().phi), s = std::sin(pose().phi);
    command_ = {c * v.vx + s * v.vy, -s * v.vx + c * v.vy, v.omega};
  }
  const auto p = pose();
  const double d = std::hypot(p.x - goal_.x, p.y - goal_.y);
  const auto nav_state = reactive_->getCurrentState();
  if (d <= params_.goal_tolerance_m + 0.05 && nav_state != mrpt::nav::CAbstractNavigator::NAVIGATING) {
    state_ = NavState::kReached;
  } else if (nav_state == mrpt::nav::CAbstractNavigator::NAV_ERROR) {
    state_ = NavState::kFailed;
    error_ = "the reactive navigator reported an error";
  } else if (nav_state == mrpt::nav::CAbstractNavigator::IDLE) {
    state_ = d <= params_.goal_tolerance_m + 0.05 ? NavState::kReached : NavState::kFailed;
    if (state_ == NavState::kFailed) error_ = "the reactive navigator stopped short of the goal";
  } else if (sim_time() - started_s_ > params_.timeout_s) {
    reactive_->cancel();
    state_ = NavState::kFailed;
    error_ = "timeout";
  }
  if (state_ != NavState::kNavigating) stop_command(*robot_->getEmergencyStopCmd());
  return state_;
}

}  // namespace tiltmap::nav
