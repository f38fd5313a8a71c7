#include "nav_core.h"

#include <cmath>

#include <mrpt/config/CConfigFileMemory.h>
#include <mrpt/core/Clock.h>
#include <mrpt/maps/CSimplePointsMap.h>
#include <mrpt/nav/planners/PlannerSimple2D.h>
#include <mrpt/nav/reactive/CRobot2NavInterfaceForSimulator.h>
#include <mrpt/nav/reactive/TWaypoint.h>
#include <mrpt/obs/CObservation2DRangeScan.h>
#include <mrpt/poses/CPose2D.h>
#include <mrpt/system/datetime.h>

namespace tiltmap::nav {

const char* state_name(NavState s) {
  switch (s) {
    case NavState::kIdle: return "idle";
    case NavState::kNavigating: return "navigating";
    case NavState::kReached: return "reached";
    case NavState::kFailed: return "failed";
  }
  return "?";
}

// The simulated robot as MRPT's navigator sees it: MRPT's own simulator interface, plus
// senseObstacles() = a 360° virtual laser ray-cast in our grid by MRPT's laserScanSimulator.
class GridNavigator::Robot : public mrpt::nav::CRobot2NavInterfaceForSimulator_Holo {
 public:
  Robot(mrpt::kinematics::CVehicleSimul_Holo& sim, const GridNavigator& owner)
      : CRobot2NavInterfaceForSimulator_Holo(sim), sim_(sim), owner_(owner) {}

  bool senseObstacles(mrpt::maps::CSimplePointsMap& obstacles, mrpt::system::TTimeStamp& timestamp) override {
    timestamp = mrpt::system::now();
    obstacles.clear();
    if (!owner_.has_grid_) return true;
    mrpt::obs::CObservation2DRangeScan scan;
    scan.aperture = static_cast<float>(2 * M_PI);
    scan.maxRange = static_cast<float>(owner_.params_.scan_range_m);
    scan.rightToLeft = true;
    scan.sensorPose = mrpt::poses::CPose3D();
    // MRPT's own threshold (0.6 of free probability): obstacles (0) stop a ray; unknown cells are
    // already free in the sensor's copy of the grid unless unknown_is_obstacle.
    owner_.sensor_grid_.laserScanSimulator(scan, mrpt::poses::CPose2D(sim_.getCurrentGTPose()), 0.6f,
                                           static_cast<size_t>(owner_.params_.scan_rays));
    for (size_t i = 0; i < scan.getScanSize(); ++i) {
      // MRPT marks a ray that crossed an unknown cell before its hit as invalid; the hit is real
      // all the same (unknown cells are passable here unless unknown_is_obstacle), so only the
      // range says whether something was hit.
      const double a = -M_PI + 2 * M_PI * static_cast<double>(i) / static_cast<double>(scan.getScanSize() - 1);
      const double r = scan.getScanRange(i);
      if (r >= scan.maxRange * 0.999) continue;  // nothing within range along this ray
      obstacles.insertPoint(static_cast<float>(r * std::cos(a)), static_cast<float>(r * std::sin(a)), 0.0f);
    }
    return true;
  }
  void sendNavigationEndEvent() override {}
  void sendNavigationStartEvent() override {}
  void sendNavigationEndDueToErrorEvent() override {}
  void sendWaySeemsBlockedEvent() override {}

 private:
  mrpt::kinematics::CVehicleSimul_Holo& sim_;
  const GridNavigator& owner_;
};

std::string reactive_config_ini(const NavParams& p) {
  char buf[8192];
  std::snprintf(buf, sizeof buf, R"ini(
[CAbstractNavigator]
dist_to_target_for_sending_event = 0
alarm_seems_not_approaching_target_timeout = 1000
dist_check_target_is_blocked = 0.5
hysteresis_check_target_is_blocked = 10
enable_time_profiler = false

[CWaypointsNavigator]
max_distance_to_allow_skip_waypoint = -1
min_timesteps_confirm_skip_waypoints = 1
waypoint_angle_tolerance = 5.0
multitarget_look_ahead = 0

[CAbstractPTGBasedReactive]
robotMax_V_mps = %.4f
robotMax_W_degps = %.4f
holonomic_method = CHolonomicFullEval
motion_decider_method = CMultiObjMotionOpt_Scalarization
ref_distance = %.4f
speedfilter_tau = 0
secure_distance_start = 0.05
secure_distance_end = 0.15
use_delays_model = false
max_distance_predicted_actual_path = 0.15
min_normalized_free_space_for_ptg_continuation = 0.2
enable_obstacle_filtering = false
evaluate_clearance = false

[CHolonomicFullEval]
factorWeights = [0.25, 0.1, 1, 0.05, 0.5, 1, 1]
factorNormalizeOrNot = [0, 0, 0, 0, 1, 1, 0]
TOO_CLOSE_OBSTACLE = 0.15
TARGET_SLOW_APPROACHING_DISTANCE = 0.10
OBSTACLE_SLOW_DOWN_DISTANCE = 0.15
HYSTERESIS_SECTOR_COUNT = 5
LOG_SCORE_MATRIX = false
clearance_threshold_ratio = 0.10
gap_width_ratio_threshold = 0.20
PHASE_COUNT = 3
PHASE1_FACTORS = [6]
PHASE1_THRESHOLD = 0.5
PHASE2_FACTORS = [4]
PHASE2_THRESHOLD = 0.7
PHASE3_FACTORS = [0 2]
PHASE3_THRESHOLD = 0.7

[CMultiObjectiveMotionOptimizerBase]
score1_name = target_distance
score1_formula = var effective_trg_d_norm := max(0,target_d_norm-move_cur_d); if(collision_free_distance>effective_trg_d_norm, 1/(1+effective_trg_d_norm^2), 0)
score2_name = collision_free_distance_score
score2_formula = var effective_trg_d_norm := max(0,target_d_norm-move_cur_d); if (collision_free_distance>(effective_trg_d_norm+0.05), 1.0, collision_free_distance)
score3_name = euclidean_nearness
score3_formula = 1/(1+dist_eucl_min^2)
score4_name = hysteresis_score
score4_formula = hysteresis
score5_name = path_index_near_target
score5_formula = var dif:=abs(target_k-move_k); if (dif>(num_paths/2)) { dif:=num_paths-dif; }; exp(-abs(dif / (num_paths/10.0)));
score6_name = ptg_priority_score
score6_formula = ptg_priority
scores_to_normalize =

[CMultiObjMotionOpt_Scalarization]
scalar_score_formula = ptg_priority_score*(0.3*target_distance + 0.5*collision_free_distance_score + 8.0*euclidean_nearness + 0.1*hysteresis_score + 0.2*path_index_near_target)

[CReactiveNavigationSystem]
min_obstacles_height = -1.0
max_obstacles_height = 10.0
PTG_COUNT = 1
PTG0_Type = CPTG_Holo_Blend
PTG0_num_paths = 100
PTG0_refDistance = %.4f
PTG0_T_ramp_max = 0.5
PTG0_v_max_mps = %.4f
PTG0_w_max_dps = %.4f
PTG0_turningRadiusReference = 0.30
PTG0_score_priority = 1.0
PTG0_robot_radius = %.4f
)ini",
                p.max_speed_m_s, p.max_turn_deg_s, p.scan_range_m, p.scan_range_m, p.max_speed_m_s, p.max_turn_deg_s,
                p.robot_radius_m);
  return buf;
}

namespace {
// MRPT's navigator reads mrpt::Clock for its timing; it runs on the simulation's time instead,
// so a navigation is deterministic and runs as fast as the CPU allows.
constexpr double kSimEpoch = 1.0e9;  // s, an arbitrary fixed origin
void set_clock(double sim_time_s) {
  mrpt::Clock::setActiveClock(mrpt::Clock::Simulated);
  mrpt::Clock::setSimulatedTime(mrpt::Clock::fromDouble(kSimEpoch + sim_time_s));
}
}  // namespace

GridNavigator::GridNavigator(const NavParams& params) : params_(params) {
  set_clock(0.0);
  robot_ = std::make_unique<Robot>(sim_, *this);
  robot_->setMinLoggingLevel(mrpt::system::LVL_ERROR);
  reactive_ = std::make_unique<mrpt::nav::CReactiveNavigationSystem>(*robot_, false, false);
  reactive_->setMinLoggingLevel(mrpt::system::LVL_ERROR);
  mrpt::config::CConfigFileMemory cfg(reactive_config_ini(params_));
  reactive_->loadConfigFile(cfg);
  reactive_->changeRobotCircularShapeRadius(params_.robot_radius_m);
  reactive_->initialize();
}

GridNavigator::~GridNavigator() = default;

std::vector<mrpt::math::TPoint2D> GridNavigator::sense() const {
  mrpt::maps::CSimplePointsMap pts;
  mrpt::system::TTimeStamp t;
  robot_->senseObstacles(pts, t);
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

void GridNavigator::set_pose(const mrpt::math::TPose2D& pose) { sim_.setCurrentGTPose(pose); }
mrpt::math::TPose2D GridNavigator::pose() const { return sim_.getCurrentGTPose(); }
mrpt::math::TTwist2D GridNavigator::velocity() const { return sim_.getCurrentGTVel(); }
double GridNavigator::sim_time() const { return sim_.getTime(); }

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
  goal_ = goal;
  started_s_ = sim_.getTime();
  error_.clear();
  reactive_->navigateWaypoints(wps);
  state_ = NavState::kNavigating;
  return true;
}

NavState GridNavigator::step() {
  if (state_ != NavState::kNavigating) {
    sim_.simulateOneTimeStep(params_.sim_dt_s);
    set_clock(sim_.getTime());
    return state_;
  }
  set_clock(sim_.getTime());
  try {
    reactive_->navigationStep();
  } catch (const std::exception& e) {
    state_ = NavState::kFailed;
    error_ = e.what();
    return state_;
  }
  sim_.simulateOneTimeStep(params_.sim_dt_s);
  set_clock(sim_.getTime());
  const auto p = pose();
  const double d = std::hypot(p.x - goal_.x, p.y - goal_.y);
  if (d <= params_.goal_tolerance_m + 0.05 &&
      reactive_->getCurrentState() != mrpt::nav::CAbstractNavigator::NAVIGATING) {
    state_ = NavState::kReached;
  } else if (reactive_->getCurrentState() == mrpt::nav::CAbstractNavigator::NAV_ERROR) {
    state_ = NavState::kFailed;
    error_ = "the reactive navigator reported an error";
  } else if (reactive_->getCurrentState() == mrpt::nav::CAbstractNavigator::IDLE) {
    state_ = d <= params_.goal_tolerance_m + 0.05 ? NavState::kReached : NavState::kFailed;
    if (state_ == NavState::kFailed) error_ = "the reactive navigator stopped short of the goal";
  } else if (sim_.getTime() - started_s_ > params_.timeout_s) {
    reactive_->cancel();
    state_ = NavState::kFailed;
    error_ = "timeout";
  }
  if (state_ == NavState::kReached) {
    mrpt::kinematics::CVehicleVelCmd_Holo stop(0, 0, 0.1, 0);
    sim_.sendVelCmd(stop);
  }
  return state_;
}

}  // namespace tiltmap::nav
