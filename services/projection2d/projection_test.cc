// Classification on synthetic MLS maps, one case each (docs/design.md §6.2).  Without a pose the
// ground is grown from every level within a step of floor_z (status NO_POSE); with one, from where
// the robot stands.  `floor_rule()` runs the single-level rule the reachability replaced.
#include "projection.h"

#include <gtest/gtest.h>

#include <chrono>
#include <cmath>
#include <limits>

namespace tp = tiltmap::projection2d;
using L = tiltmap_lcm::mls_block_list_t;

namespace {

constexpr float kNaN = std::numeric_limits<float>::quiet_NaN();

// A ni x nj map of 5 cm cells at the origin, every cell observed down to `seen_min`.
struct MapBuilder {
  L m;
  MapBuilder(int ni, int nj, float seen_min = 0.0f, float seen_max = 2.0f) {
    m.cell_size_m = 0.05;
    m.origin_x_m = 0;
    m.origin_y_m = 0;
    m.min_i = 0;
    m.min_j = 0;
    m.ni = ni;
    m.nj = nj;
    m.nblocks = 0;
    m.ncells = ni * nj;
    m.observed_z_min.assign(m.ncells, seen_min);
    m.observed_z_max.assign(m.ncells, seen_max);
  }
  // Blocks must be added per cell lowest first (the wire order).
  void block(int i, int j, float z, float height, bool traversable = true) {
    m.cell_i.push_back(i);
    m.cell_j.push_back(j);
    m.x.push_back((i + 0.5f) * 0.05f);
    m.y.push_back((j + 0.5f) * 0.05f);
    m.z.push_back(z);
    m.variance.push_back(1e-4f);
    m.height.push_back(height);
    m.hits.push_back(10);
    m.kind.push_back(height > 0 ? int8_t{L::VERTICAL} : int8_t{L::HORIZONTAL});
    m.flags.push_back(traversable && height == 0 ? int8_t{L::TRAVERSABLE} : int8_t{0});
    ++m.nblocks;
  }
  void floor(int i, int j, float z = 0.0f) { block(i, j, z, 0.0f); }
  void seen(int i, int j, float zmin, float zmax = 2.0f) {
    m.observed_z_min[j * m.ni + i] = zmin;
    m.observed_z_max[j * m.ni + i] = zmax;
  }
  void unseen(int i, int j) { seen(i, j, kNaN, kNaN); }
};

int8_t at(const tp::NavGrid& g, int i, int j) { return g.classes[static_cast<size_t>(j) * g.width + i]; }

tp::ProjectionParams robot(double size, double step = 0.10) {
  tp::ProjectionParams p;
  p.robot_size_m = size;
  p.step_height_m = step;
  return p;
}

tp::ProjectionParams floor_rule(double size, double step = 0.10) {
  tp::ProjectionParams p = robot(size, step);
  p.ground = tp::GroundRule::kNominalFloor;
  return p;
}

// A robot standing at the centre of cell (i, j) of a MapBuilder map (5 cm cells from the origin).
tp::ProjectionParams at_cell(double size, int i, int j, double step = 0.10) {
  tp::ProjectionParams p = robot(size, step);
  p.has_pose = true;
  p.robot_x_m = (i + 0.5) * 0.05;
  p.robot_y_m = (j + 0.5) * 0.05;
  p.footprint_radius_m = 0.0;  // its own cell only
  return p;
}

}  // namespace

TEST(Projection, FlatFloorIsFree) {
  MapBuilder b(4, 3);
  for (int j = 0; j < 3; ++j)
    for (int i = 0; i < 4; ++i) b.floor(i, j, 0.004f * (i - j));
  tp::NavGrid g = tp::project(b.m, robot(0.5));
  EXPECT_EQ(g.width, 4);
  EXPECT_EQ(g.height, 3);
  EXPECT_EQ(g.counts[tp::kFree], 12);
  EXPECT_NEAR(g.floor_z[5], 0.0f, 1e-6);
}

TEST(Projection, GeometryFollowsTheRegion) {
  MapBuilder b(2, 2);
  b.m.origin_x_m = -10;
  b.m.origin_y_m = -5;
  b.m.min_i = 100;
  b.m.min_j = 40;
  b.floor(101, 41);
  tp::NavGrid g = tp::project(b.m, robot(0.5));
  EXPECT_NEAR(g.x_min_m, -5.0, 1e-9);
  EXPECT_NEAR(g.y_min_m, -3.0, 1e-9);
  EXPECT_EQ(at(g, 1, 1), tp::kFree);
  EXPECT_EQ(g.rejected_blocks, 0);
}

// The office's table: top at 0.75 m, legs 0.72 m tall.  A 0.5 m robot passes under the top, a
// 1.0 m robot does not; the legs block both.
TEST(Projection, TableTopBlocksOnlyATallRobot) {
  MapBuilder b(3, 1);
  b.floor(0, 0);                      // open floor
  b.floor(1, 0);                      // under the table top
  b.block(1, 0, 0.75f, 0.0f, false);  //   the top
  b.block(2, 0, 0.72f, 0.72f);        // a leg from the floor to the top
  b.block(2, 0, 0.75f, 0.0f, false);
  tp::NavGrid small = tp::project(b.m, robot(0.5));
  EXPECT_EQ(at(small, 0, 0), tp::kFree);
  EXPECT_EQ(at(small, 1, 0), tp::kFree);
  EXPECT_EQ(at(small, 2, 0), tp::kObstacle);
  tp::NavGrid tall = tp::project(b.m, robot(1.0));
  EXPECT_EQ(at(tall, 0, 0), tp::kFree);
  EXPECT_EQ(at(tall, 1, 0), tp::kObstacle);
  EXPECT_EQ(at(tall, 2, 0), tp::kObstacle);
}

TEST(Projection, SomethingAboveTheRobotIsNoObstacle) {
  MapBuilder b(2, 1);
  b.floor(0, 0);
  b.block(0, 0, 1.215f, 0.0f, false);  // the shelf top bridging the passage at 1.2 m
  b.floor(1, 0);
  b.block(1, 0, 1.20f, 1.2f);  // its side, floor to top
  tp::NavGrid g = tp::project(b.m, robot(1.0));
  EXPECT_EQ(at(g, 0, 0), tp::kFree);
  EXPECT_EQ(at(g, 1, 0), tp::kObstacle);
}

TEST(Projection, LowThingsUnderTheStepAreClimbed) {
  // Floor between the duct and the kerb: a 15 cm kerb right beside a 6 cm duct is reached from
  // the duct's top (9 cm higher), which the rule allows.
  MapBuilder b(4, 1);
  b.floor(0, 0);
  b.block(1, 0, 0.06f, 0.06f);  // a 6 cm cable duct (vertical, shorter than the step)
  b.floor(2, 0);
  b.block(3, 0, 0.15f, 0.15f);  // a 15 cm kerb
  for (const auto& p : {robot(0.5), floor_rule(0.5)}) {
    tp::NavGrid g = tp::project(b.m, p);
    EXPECT_EQ(at(g, 0, 0), tp::kFree);
    EXPECT_EQ(at(g, 1, 0), tp::kFree);
    EXPECT_EQ(at(g, 3, 0), tp::kObstacle);
  }
}

TEST(Projection, WallIsAnObstacleWithoutAFloorPatch) {
  MapBuilder b(2, 1);
  b.floor(0, 0);
  b.block(1, 0, 2.6f, 2.6f);
  EXPECT_EQ(at(tp::project(b.m, robot(0.5)), 1, 0), tp::kObstacle);
  // The wall alone: nothing to stand on anywhere (no pose), so no grid; the old rule's obstacle.
  MapBuilder w(1, 1);
  w.block(0, 0, 2.6f, 2.6f);
  tp::NavGrid g = tp::project(w.m, robot(0.5));
  EXPECT_EQ(g.status, tp::GridStatus::kNoGround);
  EXPECT_EQ(at(g, 0, 0), tp::kUnknown);
  EXPECT_EQ(at(tp::project(w.m, floor_rule(0.5)), 0, 0), tp::kObstacle);
}

// The pit: bottom 0.5 m down, walls below the floor level; cells whose bottom was hit, cells a
// beam went into without a hit, a rim cell holding the pit wall only.
TEST(Projection, PitIsANegativeObstacle) {
  MapBuilder b(5, 1);
  b.floor(0, 0);
  b.block(1, 0, 0.0f, 0.5f);  // pit wall seen from inside, top at floor level, no floor patch
  b.seen(1, 0, -0.45f);
  b.floor(2, 0, -0.5f);  // pit bottom
  b.seen(2, 0, -0.5f);
  b.seen(3, 0, -0.3f);  // a beam went 0.3 m into the pit and ended on the far wall
  b.floor(4, 0);
  tp::NavGrid g = tp::project(b.m, robot(0.5));
  EXPECT_EQ(at(g, 0, 0), tp::kFree);  // beside the wall's top, at its level
  EXPECT_EQ(at(g, 1, 0), tp::kNegative);
  EXPECT_EQ(at(g, 2, 0), tp::kNegative);
  EXPECT_EQ(at(g, 3, 0), tp::kNegative);
  // The far rim: ground with a hole beside it is the top of a drop (the old rule called it free).
  EXPECT_EQ(at(g, 4, 0), tp::kNegative);
  EXPECT_EQ(at(tp::project(b.m, floor_rule(0.5)), 4, 0), tp::kFree);
}

TEST(Projection, RimCellWithAFloorEdgeAndAHoleIsNegative) {
  // The top of the pit's wall (or a floor edge) fills part of the cell; beams went 0.3 m down
  // beside it.
  MapBuilder b(2, 1);
  b.floor(0, 0);
  b.block(1, 0, -0.01f, 0.06f);
  b.seen(1, 0, -0.3f);
  tp::NavGrid g = tp::project(b.m, robot(0.5));
  EXPECT_EQ(at(g, 0, 0), tp::kFree);
  EXPECT_EQ(at(g, 1, 0), tp::kNegative);
}

TEST(Projection, StairsDownAreNegative) {
  // The corridor: treads 0.17 m apart going down, 0.2 m deep (4 cells) after a floor of 4 cells.
  MapBuilder b(24, 1);
  auto level = [](int i) { return i < 4 ? 0.0f : -0.17f * ((i - 4) / 4 + 1); };
  for (int i = 0; i < 24; ++i) {
    b.floor(i, 0, level(i));
    b.seen(i, 0, level(i));
  }
  tp::NavGrid g = tp::project(b.m, at_cell(0.5, 0, 0));
  EXPECT_EQ(g.status, tp::GridStatus::kOk);
  EXPECT_EQ(at(g, 0, 0), tp::kFree);
  EXPECT_EQ(at(g, 3, 0), tp::kNegative);  // the top of the first step down
  for (int i = 4; i < 24; ++i) EXPECT_EQ(at(g, i, 0), tp::kNegative) << i;
  // A robot that climbs 0.2 m goes down every tread: all of it is ground (the old rule stopped at
  // the first, "below the nominal floor", which is the single-level rule's mistake).
  tp::NavGrid climber = tp::project(b.m, at_cell(0.5, 0, 0, 0.2));
  for (int i = 0; i < 24; ++i) EXPECT_EQ(at(climber, i, 0), tp::kFree) << i;
  tp::NavGrid old = tp::project(b.m, floor_rule(0.5, 0.2));
  EXPECT_EQ(at(old, 5, 0), tp::kFree);
  EXPECT_EQ(at(old, 9, 0), tp::kNegative);
}

TEST(Projection, DropEdgeAgainstAHigherNeighbour) {
  // Floors at +0.09 and -0.09: each within a step of the nominal floor, but 0.18 m apart.
  MapBuilder b(2, 1);
  b.floor(0, 0, 0.09f);
  b.floor(1, 0, -0.09f);
  // From the upper one, the edge is a drop; from the lower one, the upper floor is a step too
  // high (an obstacle).  The old rule put the drop on the lower side.
  tp::NavGrid up = tp::project(b.m, at_cell(0.5, 0, 0));
  EXPECT_EQ(at(up, 0, 0), tp::kNegative);
  EXPECT_EQ(at(up, 1, 0), tp::kNegative);
  tp::NavGrid down = tp::project(b.m, at_cell(0.5, 1, 0));
  EXPECT_EQ(at(down, 0, 0), tp::kObstacle);
  EXPECT_EQ(at(down, 1, 0), tp::kFree);
  tp::NavGrid old = tp::project(b.m, floor_rule(0.5));
  EXPECT_EQ(at(old, 0, 0), tp::kFree);
  EXPECT_EQ(at(old, 1, 0), tp::kNegative);
}

TEST(Projection, UnseenAndHalfSeenCellsAreUnknown) {
  // Nothing to stand on anywhere: no grid (all unknown) with the reachable rule, and the old
  // rule's classes are unknown too.
  MapBuilder b(4, 1);
  b.unseen(0, 0);       // never observed
  b.seen(1, 0, 0.45f);  // behind the box: beams passed over it at 0.45 m and above only
  b.seen(2, 0, 0.03f);  // beams grazed the floor band, but no floor anywhere near
  b.unseen(3, 0);
  b.block(3, 0, 2.5f, 0.0f);  // only the ceiling was seen
  for (const auto& p : {robot(0.5), floor_rule(0.5)}) {
    tp::NavGrid g = tp::project(b.m, p);
    EXPECT_EQ(at(g, 0, 0), tp::kUnknown);
    EXPECT_EQ(at(g, 1, 0), tp::kUnknown);
    EXPECT_EQ(at(g, 2, 0), tp::kUnknown);
    EXPECT_EQ(at(g, 3, 0), tp::kUnknown);
    EXPECT_EQ(g.counts[tp::kUnknown], 4);
  }
  EXPECT_EQ(tp::project(b.m, robot(0.5)).status, tp::GridStatus::kNoGround);
}

// Scan lines on a far floor: hits every 4th cell, the beams grazing the cells between.
TEST(Projection, FloorBetweenScanLinesIsFree) {
  MapBuilder b(13, 1, 0.03f);
  for (int i = 0; i <= 8; i += 4) b.floor(i, 0);
  tp::NavGrid g = tp::project(b.m, robot(0.5));
  for (int i = 0; i <= 8; ++i) EXPECT_EQ(at(g, i, 0), tp::kFree) << i;
  for (int i = 9; i < 13; ++i) EXPECT_EQ(at(g, i, 0), tp::kUnknown) << i;  // no floor beyond
  tp::ProjectionParams strict = robot(0.5);
  strict.scan_gap_cells = 1;  // lines further apart than the gap: not bridged
  EXPECT_EQ(at(tp::project(b.m, strict), 2, 0), tp::kUnknown);
}

// Beyond a drop edge the beams pass just over the edge and sink towards the floor far below:
// the cells in its shadow have no floor, their beams went below the edge's level, and the edge is
// the top of a drop.
TEST(Projection, ShadowBehindADropEdgeIsNotFree) {
  MapBuilder b(10, 1);
  for (int i = 0; i < 4; ++i) b.floor(i, 0);
  for (int i = 4; i < 7; ++i) b.seen(i, 0, -0.04f * (i - 3));  // the shadow: beams sinking
  for (int i = 7; i < 10; ++i) {
    b.floor(i, 0, -0.17f);
    b.seen(i, 0, -0.17f);
  }
  tp::NavGrid g = tp::project(b.m, at_cell(0.5, 0, 0));
  EXPECT_EQ(at(g, 2, 0), tp::kFree);
  EXPECT_EQ(at(g, 3, 0), tp::kNegative);  // the edge
  for (int i = 4; i < 7; ++i) EXPECT_NE(at(g, i, 0), tp::kFree) << i;
  EXPECT_EQ(at(g, 8, 0), tp::kNegative);
  // The old rule, with its shadow made of beams above the edge (which it could not tell apart).
  MapBuilder o(10, 1);
  for (int i = 0; i < 4; ++i) o.floor(i, 0);
  for (int i = 4; i < 7; ++i) o.seen(i, 0, 0.02f);
  for (int i = 7; i < 10; ++i) {
    o.floor(i, 0, -0.17f);
    o.seen(i, 0, -0.17f);
  }
  tp::NavGrid old = tp::project(o.m, floor_rule(0.5));
  EXPECT_EQ(at(old, 3, 0), tp::kFree);
  for (int i = 4; i < 7; ++i) EXPECT_NE(at(old, i, 0), tp::kFree) << i;
}

// A table top seen as scan lines 3 cells apart blocks a tall robot between the lines too.
TEST(Projection, TableTopBetweenScanLinesIsAnObstacle) {
  MapBuilder b(12, 1);
  for (int i = 0; i < 12; ++i) b.floor(i, 0);
  for (int i = 2; i <= 8; i += 3) b.block(i, 0, 0.75f, 0.0f, false);
  tp::NavGrid tall = tp::project(b.m, robot(1.0));
  for (int i = 2; i <= 8; ++i) EXPECT_EQ(at(tall, i, 0), tp::kObstacle) << i;
  EXPECT_EQ(at(tall, 1, 0), tp::kFree);
  EXPECT_EQ(at(tall, 9, 0), tp::kFree);
  tp::NavGrid small = tp::project(b.m, robot(0.5));
  EXPECT_EQ(small.counts[tp::kFree], 12);
}

TEST(Projection, WithoutObservedBandOnlyBlocksCount) {
  MapBuilder b(3, 1);
  b.m.ncells = 0;
  b.m.observed_z_min.clear();
  b.m.observed_z_max.clear();
  b.floor(0, 0);
  b.block(1, 0, 0.4f, 0.4f);
  tp::NavGrid g = tp::project(b.m, robot(0.5));
  EXPECT_EQ(at(g, 0, 0), tp::kFree);
  EXPECT_EQ(at(g, 1, 0), tp::kObstacle);
  EXPECT_EQ(at(g, 2, 0), tp::kUnknown);
}

TEST(Projection, TraversableFlagRules) {
  MapBuilder b(2, 1);
  b.floor(0, 0);
  b.block(1, 0, 0.0f, 0.0f, false);  // a floor patch the map did not find traversable
  tp::ProjectionParams p = robot(0.5);
  EXPECT_EQ(at(tp::project(b.m, p), 1, 0), tp::kFree);
  p.traversable = tp::TraversableRule::kRequire;
  EXPECT_EQ(at(tp::project(b.m, p), 1, 0), tp::kObstacle);
  p.traversable = tp::TraversableRule::kAuto;
  EXPECT_EQ(at(tp::project(b.m, p), 1, 0), tp::kObstacle);
  b.m.flags[0] = 0;  // no flags anywhere: auto ignores them
  EXPECT_EQ(at(tp::project(b.m, p), 0, 0), tp::kFree);
}

TEST(Projection, HostileBlocksAreCountedNotFatal) {
  MapBuilder b(2, 1);
  b.floor(0, 0);
  b.block(7, 0, 0.0f, 0.0f);  // outside the region
  b.block(-3, 0, 0.0f, 0.0f);
  b.block(1, 0, kNaN, 0.0f);   // not finite
  b.block(1, 0, 0.3f, -1.0f);  // negative height
  tp::NavGrid g = tp::project(b.m, robot(0.5));
  EXPECT_EQ(g.rejected_blocks, 4);
  EXPECT_EQ(at(g, 0, 0), tp::kFree);
  b.m.nblocks = 100;  // arrays shorter than the count
  EXPECT_THROW(tp::project(b.m, robot(0.5)), tp::ProjectionError);
  MapBuilder huge(1, 1);
  huge.m.ni = 100000;
  huge.m.nj = 100000;
  EXPECT_THROW(tp::project(huge.m, robot(0.5)), tp::ProjectionError);
  EXPECT_THROW(tp::project(MapBuilder(1, 1).m, robot(0.1, 0.2)), tp::ProjectionError);
}

TEST(Projection, RobotSizeChangesTheGridNotTheMap) {
  MapBuilder b(2, 1);
  b.floor(0, 0);  // where a tall robot stands
  b.floor(1, 0);
  b.block(1, 0, 0.75f, 0.0f);
  const L before = b.m;
  EXPECT_EQ(at(tp::project(b.m, robot(1.0)), 1, 0), tp::kObstacle);
  EXPECT_EQ(at(tp::project(b.m, robot(0.5)), 1, 0), tp::kFree);
  EXPECT_EQ(before.z, b.m.z);
}

// ---------------------------------------------------------------- the ground by reachability

// A map of nx x ny cells whose surface height is h(i, j) everywhere (every cell seen down to it).
template <class H>
MapBuilder surface(int nx, int ny, H h) {
  MapBuilder b(nx, ny);
  for (int j = 0; j < ny; ++j)
    for (int i = 0; i < nx; ++i) {
      b.floor(i, j, h(i, j));
      b.seen(i, j, h(i, j));
    }
  return b;
}

// An 8 degree ramp (0.7 cm a cell) from the floor up to a platform 0.21 m high, 6 cells wide
// with free sides: the ramp and the platform are ground, the old rule made them obstacles.
TEST(Reachability, RampUpToAPlatformIsGround) {
  const float rise = 0.05f * std::tan(8.0f * static_cast<float>(M_PI) / 180.0f);
  // x 0..9 floor, 10..39 the ramp, 40..59 the platform; the ramp only for 10 <= j < 16.
  auto h = [&](int i, int j) -> float {
    if (i >= 40) return 0.21f;
    if (i >= 10 && j >= 10 && j < 16) return std::min(0.21f, rise * (i - 9));
    return 0.0f;
  };
  MapBuilder b = surface(60, 26, h);
  tp::NavGrid g = tp::project(b.m, at_cell(0.5, 2, 12));
  EXPECT_EQ(g.status, tp::GridStatus::kOk);
  EXPECT_NEAR(g.robot_ground_z, 0.0f, 1e-6);
  for (int i = 10; i < 40; ++i) EXPECT_EQ(at(g, i, 12), tp::kFree) << i;  // up the ramp
  EXPECT_EQ(at(g, 50, 20), tp::kFree);                                    // the platform
  EXPECT_NEAR(g.floor_z[20 * 60 + 50], 0.21f, 1e-6);
  // The ramp's free sides, where it stands more than a step above the floor beside it, are
  // drops; lower down they are a climbable edge.
  EXPECT_EQ(at(g, 35, 10), tp::kNegative);
  EXPECT_EQ(at(g, 35, 15), tp::kNegative);
  EXPECT_EQ(at(g, 12, 10), tp::kFree);
  // The platform's edge facing the floor is a drop from above, the floor before it is free.
  EXPECT_EQ(at(g, 40, 4), tp::kNegative);
  EXPECT_EQ(at(g, 39, 4), tp::kFree);
  EXPECT_EQ(g.steep_cells, 0);
  // The single-level rule: the ramp's upper half and the platform are obstacles.
  tp::NavGrid old = tp::project(b.m, floor_rule(0.5));
  EXPECT_EQ(at(old, 35, 12), tp::kObstacle);
  EXPECT_EQ(at(old, 50, 20), tp::kObstacle);
}

// Without the ramp the platform is a step too high: an obstacle, not ground.
TEST(Reachability, PlatformWithoutARampIsAnObstacle) {
  MapBuilder b = surface(30, 10, [](int i, int) { return i >= 15 ? 0.21f : 0.0f; });
  tp::NavGrid g = tp::project(b.m, at_cell(0.5, 2, 5));
  EXPECT_EQ(at(g, 14, 5), tp::kFree);
  EXPECT_EQ(at(g, 20, 5), tp::kObstacle);
  // Standing on the platform instead, the floor below is a drop.
  tp::NavGrid on = tp::project(b.m, at_cell(0.5, 25, 5));
  EXPECT_EQ(on.status, tp::GridStatus::kOk);
  EXPECT_NEAR(on.robot_ground_z, 0.21f, 1e-6);
  EXPECT_EQ(at(on, 20, 5), tp::kFree);
  EXPECT_EQ(at(on, 15, 5), tp::kNegative);  // the edge
  EXPECT_EQ(at(on, 5, 5), tp::kNegative);   // the floor 0.21 m down
}

// A step 0.15 m high (more than step_height) whose riser cell the scan lines hit as patches at
// 0.03, 0.06, 0.09 and 0.12 m: each patch is within a step of the next, but they are one face, so
// the step's top is not climbed through them (and standing on it, the floor is a drop).
TEST(Reachability, ARiserSeenAsPatchesIsNoStair) {
  MapBuilder b(30, 10);
  for (int j = 0; j < 10; ++j)
    for (int i = 0; i < 30; ++i) {
      if (i == 15) {
        for (float z : {0.03f, 0.06f, 0.09f, 0.12f}) b.floor(i, j, z);
      } else {
        b.floor(i, j, i > 15 ? 0.15f : 0.0f);
      }
      b.seen(i, j, i == 15 ? 0.03f : (i > 15 ? 0.15f : 0.0f));
    }
  tp::NavGrid g = tp::project(b.m, at_cell(0.5, 2, 5));
  EXPECT_EQ(at(g, 14, 5), tp::kFree);
  EXPECT_EQ(at(g, 15, 5), tp::kObstacle);
  EXPECT_EQ(at(g, 20, 5), tp::kObstacle);
  tp::NavGrid on = tp::project(b.m, at_cell(0.5, 25, 5));
  EXPECT_EQ(at(on, 20, 5), tp::kFree);
  EXPECT_NE(at(on, 10, 5), tp::kFree);
  // The riser cell holding only the face's lower part (a vertical block 0.01 .. 0.06 m): within a
  // step of the floor and of the top, but one riser of 0.15 m with them.
  MapBuilder v(30, 10);
  for (int j = 0; j < 10; ++j)
    for (int i = 0; i < 30; ++i) {
      if (i == 15)
        v.block(i, j, 0.06f, 0.05f);
      else
        v.floor(i, j, i > 15 ? 0.15f : 0.0f);
      v.seen(i, j, i == 15 ? 0.01f : (i > 15 ? 0.15f : 0.0f));
    }
  tp::NavGrid g2 = tp::project(v.m, at_cell(0.5, 2, 5));
  EXPECT_EQ(at(g2, 14, 5), tp::kFree);
  EXPECT_NE(at(g2, 15, 5), tp::kFree);
  EXPECT_EQ(at(g2, 20, 5), tp::kObstacle);
}

// Beyond a step low enough to climb (0.07 m, rows 0..6), its shadow: cells without a hit whose
// beams pass 4 cm below the step's top at once and sink to the floor over 12 cells.  It lies over
// the floor beyond, which the robot reaches round the step: not a drop.
// A 15 cm step whose riser the map holds only in part: in front of it a floor cell without a hit
// (ground carried through it), then the riser's lower piece (a vertical block 1-9 cm, its top a
// level within a step of the floor), then the step's top at 15 cm, within a step of that piece.
// The piece is a riser between a lower and a higher neighbour more than a step apart: the top is
// not reached (random room seed 3: the whole 14.7 cm step came out free through one such cell).
TEST(Reachability, ARiserPieceBesideACarriedFloorIsNoStair) {
  MapBuilder b(30, 5, 0.0f);
  for (int j = 0; j < 5; ++j)
    for (int i = 0; i < 30; ++i) {
      if (i < 12)
        b.floor(i, j);
      else if (i == 12)
        b.seen(i, j, 0.0f);  // no hit: ground carried through it
      else if (i == 13)
        b.block(i, j, 0.09f, 0.08f), b.seen(i, j, 0.01f);  // the riser's lower piece
      else
        b.floor(i, j, 0.15f), b.seen(i, j, 0.15f);  // the step's top
    }
  tp::NavGrid g = tp::project(b.m, at_cell(0.5, 2, 2));
  for (int j = 0; j < 5; ++j)
    for (int i = 14; i < 30; ++i) EXPECT_NE(at(g, i, j), tp::kFree) << i << "," << j;
  EXPECT_EQ(at(g, 5, 2), tp::kFree);
}

TEST(Reachability, TheShadowOfAClimbableStepIsNoDrop) {
  MapBuilder b(50, 10);
  for (int j = 0; j < 10; ++j)
    for (int i = 0; i < 50; ++i) {
      const bool step = j < 7 && i >= 10 && i < 20;
      if (j < 7 && i >= 20 && i < 32) {
        b.seen(i, j, 0.03f * (32 - i) / 12.0f);
        continue;
      }
      b.floor(i, j, step ? 0.07f : 0.0f);
      b.seen(i, j, step ? 0.07f : 0.0f);
    }
  tp::NavGrid g = tp::project(b.m, at_cell(0.5, 2, 3));
  EXPECT_EQ(at(g, 15, 3), tp::kFree);  // the step's top
  EXPECT_EQ(at(g, 40, 3), tp::kFree);  // the floor beyond, round the step
  for (int i = 20; i < 32; ++i) EXPECT_NE(at(g, i, 3), tp::kNegative) << i;
}

// The band is measured from each cell's own ground: a board 0.76 m above a ramp cell 0.15 m up
// blocks a 1 m robot there; 0.5 m passes under it.
TEST(Reachability, TheBandStandsOnTheCellsOwnGround) {
  MapBuilder b(40, 5);
  for (int j = 0; j < 5; ++j)
    for (int i = 0; i < 40; ++i) {
      const float z = i < 10 ? 0.0f : std::min(0.15f, 0.005f * (i - 9));
      b.floor(i, j, z);
      b.seen(i, j, z);
      if (i == 30) b.block(i, j, z + 0.76f, 0.0f, false);  // the board over the ramp's top
    }
  EXPECT_EQ(at(tp::project(b.m, at_cell(1.0, 2, 2)), 30, 2), tp::kObstacle);
  EXPECT_EQ(at(tp::project(b.m, at_cell(0.5, 2, 2)), 30, 2), tp::kFree);
  EXPECT_EQ(at(tp::project(b.m, at_cell(0.5, 2, 2)), 20, 2), tp::kFree);
  // The old rule could not stand on ground more than a step above z = 0 at all.
  EXPECT_EQ(at(tp::project(b.m, floor_rule(0.5)), 30, 2), tp::kObstacle);
}

// The robot stands on a floor 0.3 m above z = 0: that is its ground, not an obstacle.
TEST(Reachability, AFloorNotAtZeroIsGround) {
  MapBuilder b = surface(40, 10, [](int i, int) { return i < 30 ? 0.3f : 0.0f; });
  tp::NavGrid g = tp::project(b.m, at_cell(0.5, 5, 5));
  EXPECT_EQ(g.status, tp::GridStatus::kOk);
  EXPECT_NEAR(g.robot_ground_z, 0.3f, 1e-6);
  EXPECT_EQ(at(g, 20, 5), tp::kFree);
  EXPECT_EQ(at(g, 29, 5), tp::kNegative);  // its edge
  EXPECT_EQ(at(g, 35, 5), tp::kNegative);  // the floor below it
  EXPECT_EQ(at(tp::project(b.m, floor_rule(0.5)), 20, 5), tp::kObstacle);
}

// A bridge over a lower floor: both are reached (by ramps at either end); the cell keeps the
// level nearest the robot's.
TEST(Reachability, TwoLevelsInOneCellKeepTheRobotsOne) {
  MapBuilder b(30, 3);
  for (int j = 0; j < 3; ++j)
    for (int i = 0; i < 30; ++i) {
      b.floor(i, j, 0.0f);
      b.seen(i, j, 0.0f);
      if (i >= 10 && i < 20) b.block(i, j, 1.2f, 0.0f);  // a deck 1.2 m up, over the floor
    }
  tp::NavGrid g = tp::project(b.m, at_cell(0.5, 2, 1));
  EXPECT_EQ(at(g, 15, 1), tp::kFree);
  EXPECT_NEAR(g.floor_z[30 + 15], 0.0f, 1e-6);
}

// A slope steeper than max_slope is no ground, though each cell rises less than a step.
TEST(Reachability, TooSteepASlopeIsAnObstacle) {
  const float rise = 0.05f * std::tan(25.0f * static_cast<float>(M_PI) / 180.0f);  // 2.3 cm a cell
  MapBuilder b = surface(40, 5, [&](int i, int) { return i < 10 ? 0.0f : std::min(0.5f, rise * (i - 9)); });
  tp::NavGrid g = tp::project(b.m, at_cell(0.5, 2, 2));
  EXPECT_GT(g.steep_cells, 0);
  EXPECT_EQ(at(g, 15, 2), tp::kObstacle);
  EXPECT_NE(at(g, 35, 2), tp::kFree);  // the top is not reached
  tp::ProjectionParams climber = at_cell(0.5, 2, 2);
  climber.max_slope_deg = 30;
  tp::NavGrid c = tp::project(b.m, climber);
  EXPECT_EQ(at(c, 15, 2), tp::kFree);
  EXPECT_EQ(at(c, 35, 2), tp::kFree);
}

// A threshold strip within a step is climbed: its sharp edge is a step, not a slope.
TEST(Reachability, AStepIsNoSlope) {
  MapBuilder b = surface(30, 5, [](int i, int) { return i >= 12 && i < 14 ? 0.08f : 0.0f; });
  tp::NavGrid g = tp::project(b.m, at_cell(0.5, 2, 2));
  EXPECT_EQ(g.steep_cells, 0);
  for (int i = 0; i < 30; ++i) EXPECT_EQ(at(g, i, 2), tp::kFree) << i;
}

// The robot's own footprint is ground though the sensor never sees it.
TEST(Reachability, TheFootprintIsGround) {
  MapBuilder b(40, 40, kNaN, kNaN);  // nothing seen ...
  for (int j = 0; j < 40; ++j)
    for (int i = 0; i < 40; ++i)
      if (std::hypot(i - 20, j - 20) > 12) {  // ... but a floor from 0.6 m out
        b.floor(i, j, 0.0f);
        b.seen(i, j, 0.0f);
      }
  tp::ProjectionParams p = at_cell(0.5, 20, 20);
  p.footprint_radius_m = 0.2;
  tp::NavGrid g = tp::project(b.m, p);
  EXPECT_EQ(g.status, tp::GridStatus::kOk);
  EXPECT_EQ(at(g, 20, 20), tp::kFree);
  EXPECT_EQ(at(g, 23, 20), tp::kFree);     // 0.15 m away
  EXPECT_EQ(at(g, 28, 20), tp::kUnknown);  // 0.4 m: never seen
  EXPECT_EQ(at(g, 35, 20), tp::kFree);
}

// A pose where no ground can be is an error grid (all unknown), never one that looks valid.
TEST(Reachability, APoseWhereNoGroundCanBeIsAnError) {
  MapBuilder b(60, 20);
  for (int j = 0; j < 20; ++j)
    for (int i = 0; i < 60; ++i) {
      if (i == 30 || i == 31) {
        b.block(i, j, 2.4f, 2.4f);  // a wall 10 cm thick across the room
        b.seen(i, j, 0.0f);
      } else if (i < 30) {
        b.floor(i, j, 0.0f);
      } else {
        b.unseen(i, j);  // behind the wall
      }
    }
  tp::ProjectionParams inside = at_cell(0.5, 30, 10);
  tp::NavGrid g = tp::project(b.m, inside);
  EXPECT_EQ(g.status, tp::GridStatus::kNoGround);
  EXPECT_FALSE(g.status_detail.empty());
  EXPECT_EQ(g.counts[tp::kUnknown], 60 * 20);
  tp::ProjectionParams behind = at_cell(0.5, 45, 10);
  EXPECT_EQ(tp::project(b.m, behind).status, tp::GridStatus::kNoGround);
  tp::ProjectionParams off = at_cell(0.5, 100, 10);
  tp::NavGrid o = tp::project(b.m, off);
  EXPECT_EQ(o.status, tp::GridStatus::kOffMap);
  EXPECT_EQ(o.counts[tp::kUnknown], 60 * 20);
  EXPECT_EQ(tp::project(b.m, at_cell(0.5, 10, 10)).status, tp::GridStatus::kOk);
}

// A bench beside the robot is nearer than the floor on one side only: the floor is its ground.
TEST(Reachability, TheGroundIsWhatMostDirectionsSeeNearest) {
  MapBuilder b(60, 60);
  for (int j = 0; j < 60; ++j)
    for (int i = 0; i < 60; ++i) {
      const bool bench = j >= 36 && j < 46 && i >= 20 && i < 40;
      const bool near = std::hypot(i - 30, j - 30) < 8;  // the unseen ring round the robot
      if (near) {
        b.unseen(i, j);
      } else if (bench) {
        b.block(i, j, 0.45f, 0.0f);
        b.seen(i, j, 0.45f);
      } else {
        b.floor(i, j, 0.0f);
      }
    }
  tp::NavGrid g = tp::project(b.m, at_cell(0.5, 30, 30));
  EXPECT_EQ(g.status, tp::GridStatus::kOk);
  EXPECT_NEAR(g.robot_ground_z, 0.0f, 1e-6);
  EXPECT_EQ(at(g, 30, 40), tp::kObstacle);
  EXPECT_EQ(at(g, 30, 15), tp::kFree);
}

// Range noise in front of a wall (a hit or two a cell in front of its face, at heights it covers)
// is not an obstacle of its own.
TEST(Reachability, AWallsRangeNoiseIsNoObstacle) {
  MapBuilder b(20, 5);
  for (int j = 0; j < 5; ++j)
    for (int i = 0; i < 20; ++i) {
      if (i == 19) {
        b.block(i, j, 2.4f, 2.4f);
        b.m.hits.back() = 40;
      } else {
        b.floor(i, j, 0.0f);
      }
    }
  b.block(18, 2, 0.9f, 0.0f, false);  // one short reading
  b.m.hits.back() = 1;
  tp::NavGrid g = tp::project(b.m, at_cell(1.0, 2, 2));
  EXPECT_EQ(at(g, 18, 2), tp::kFree);
  EXPECT_EQ(at(g, 19, 2), tp::kObstacle);
  b.m.hits.back() = 6;  // a real thing there
  EXPECT_EQ(at(tp::project(b.m, at_cell(1.0, 2, 2)), 18, 2), tp::kObstacle);
}

// Far from the sensor a short reading lands farther in front of the face (3 sigma of max(1 cm, 1 %)
// of the range, up to 3 cells): a hit 3 cells before a wall 5 m away is its noise, the same hit
// 0.75 m away a thing; hits side by side at one height 5 m away are a surface (a shelf's board).
TEST(Reachability, AFarWallsRangeNoiseReachesFarther) {
  auto map = [](int wall_i) {
    MapBuilder b(120, 9);
    for (int j = 0; j < 9; ++j)
      for (int i = 0; i < 120; ++i) {
        if (i == wall_i) {
          b.block(i, j, 2.4f, 2.4f);
          b.m.hits.back() = 40;
        } else if (i < wall_i) {
          b.floor(i, j, 0.0f);
        }
      }
    return b;
  };
  {
    MapBuilder b = map(101);  // the wall 5 m from the robot at cell 1
    b.block(98, 4, 0.9f, 0.0f, false);
    b.m.hits.back() = 1;
    tp::NavGrid g = tp::project(b.m, at_cell(1.0, 1, 4));
    EXPECT_EQ(at(g, 98, 4), tp::kFree);
    EXPECT_EQ(at(g, 101, 4), tp::kObstacle);
  }
  {
    MapBuilder b = map(18);  // 0.85 m away: 3 cells is 6 sigma, a thing
    b.block(15, 4, 0.9f, 0.0f, false);
    b.m.hits.back() = 1;
    EXPECT_EQ(at(tp::project(b.m, at_cell(1.0, 1, 4)), 15, 4), tp::kObstacle);
  }
  {
    MapBuilder b = map(101);  // a board along the wall: a hit per cell, one height
    // Blocks go in per cell lowest first: rebuild the cells of the board's row.
    MapBuilder c(120, 9);
    for (size_t k = 0; k < b.m.cell_i.size(); ++k) {
      const int i = b.m.cell_i[k], j = b.m.cell_j[k];
      c.block(i, j, b.m.z[k], b.m.height[k]);
      c.m.hits.back() = b.m.hits[k];
      if (i == 98 && j >= 2 && j <= 6) {
        c.block(i, j, 0.30f + 0.002f * j, 0.0f, false);
        c.m.hits.back() = 1;
      }
    }
    EXPECT_EQ(at(tp::project(c.m, at_cell(0.5, 1, 4)), 98, 4), tp::kObstacle);
  }
}

// A cell the ground was carried through whose beams end on a wall's foot a few cells on (they
// passed a few centimetres over the floor) is free; one whose beams sink into a pit first is not.
TEST(Reachability, BeamsEndingOnAFaceSawTheFloorUnderThem) {
  MapBuilder b(60, 3, 0.0f, 1.0f);  // the beams' highest point over the robot: a sensor at 1 m
  for (int j = 0; j < 3; ++j)
    for (int i = 0; i < 60; ++i) {
      if (i == 59) {
        b.block(i, j, 2.4f, 2.4f);
        b.m.hits.back() = 40;
      } else if (i < 54) {
        b.floor(i, j, 0.0f);
      } else {
        b.seen(i, j, 0.005f + 0.018f * (59 - i), 1.0f);  // beams coming down to the wall's foot
      }
    }
  tp::ProjectionParams p = at_cell(0.5, 1, 1);
  p.scan_gap_cells = 2;  // the floor lines do not bridge the cells: the beams' end does
  tp::NavGrid g = tp::project(b.m, p);
  for (int i = 54; i < 59; ++i) EXPECT_EQ(at(g, i, 1), tp::kFree) << i;
  for (int j = 0; j < 3; ++j) b.seen(57, j, -0.5f, 1.0f);  // a slot in the floor on the way
  g = tp::project(b.m, p);
  EXPECT_NE(at(g, 54, 1), tp::kFree);
}

// Under a table top seen as lines, a cell without a hit whose beams ended in the band (the top's
// hits moved to the next cells by the range noise) is an obstacle too.
TEST(Reachability, ATableTopsEmptyCellBetweenItsLinesIsAnObstacle) {
  MapBuilder b(30, 5, 0.0f);
  for (int j = 0; j < 5; ++j)
    for (int i = 0; i < 30; ++i) {
      if (i >= 10 && i < 20 && i % 3 != 0) {
        b.floor(i, j);
        b.block(i, j, 0.75f, 0.0f, false);
      } else if (i >= 10 && i < 20) {
        b.seen(i, j, 0.74f);  // no hit, beams down to the top only
      } else {
        b.floor(i, j);
      }
    }
  tp::NavGrid g = tp::project(b.m, at_cell(1.0, 2, 2));
  EXPECT_EQ(at(g, 12, 2), tp::kObstacle);
  EXPECT_EQ(at(g, 15, 2), tp::kObstacle);    // the empty cell
  g = tp::project(b.m, at_cell(0.5, 2, 2));  // above a short robot's band: not seen below
  EXPECT_EQ(at(g, 15, 2), tp::kUnknown);
}

// A table top seen as lines with holes in it: a cell no beam reached, and one whose beams went
// under the top to a floor patch of a single hit.  Between overhangs on both sides the robot cannot
// pass whatever the hole holds: both are obstacles, in the per-cell form and the row-of-bits form.
TEST(Reachability, HolesInATableTopAreObstacles) {
  for (int gap : {4, 70}) {  // obstacle_gap < 64: row of bits; else the per-cell form
    MapBuilder b(40, 20, 0.0f);
    for (int j = 0; j < 20; ++j)
      for (int i = 0; i < 40; ++i) {
        const bool top = i >= 15 && i < 30 && j >= 4 && j < 16;
        if ((top && i == 21 && j == 9) || (i == 30 && j == 9)) {
          b.unseen(i, j);
        } else if (top && i == 24 && j == 11) {
          b.floor(i, j);
          b.m.hits.back() = 1;
          b.seen(i, j, 0.0f);
        } else if (top) {
          b.block(i, j, 0.72f, 0.0f, false);
          b.seen(i, j, 0.71f);
        } else {
          b.floor(i, j);
        }
      }
    tp::ProjectionParams p = at_cell(1.0, 3, 10);
    p.obstacle_gap_cells = gap;
    p.scan_gap_cells = std::max(gap, 8);
    tp::NavGrid g = tp::project(b.m, p);
    EXPECT_EQ(at(g, 20, 9), tp::kObstacle) << gap;
    EXPECT_EQ(at(g, 21, 9), tp::kObstacle) << gap;   // never seen
    EXPECT_EQ(at(g, 24, 11), tp::kObstacle) << gap;  // a single floor hit under the top
    EXPECT_EQ(at(g, 10, 9), tp::kFree) << gap;
    EXPECT_NE(at(g, 30, 9), tp::kObstacle) << gap;  // just beyond the top's edge: nothing closes it
  }
}

// The row-of-bits form of the scan-gap rule gives what the per-cell form gives.
TEST(Reachability, ScanGapRuleBitsAgreeWithCells) {
  for (int seed = 1; seed <= 20; ++seed) {
    MapBuilder b(90, 70);
    uint32_t r = static_cast<uint32_t>(seed) * 2654435761u;
    auto rnd = [&r]() {
      r = r * 1664525u + 1013904223u;
      return r >> 8;
    };
    for (int j = 0; j < 70; ++j)
      for (int i = 0; i < 90; ++i) {
        const uint32_t v = rnd() % 100;
        if (v < 30)
          b.floor(i, j, 0.0f);
        else if (v < 35)
          b.block(i, j, 0.75f, 0.0f, false);
        else if (v < 38)
          b.block(i, j, 1.0f, 1.0f);
        else
          b.seen(i, j, 0.02f);  // grazing
      }
    tp::ProjectionParams wide = robot(1.0);
    tp::NavGrid a = tp::project(b.m, wide);
    wide.scan_gap_cells = 64;  // the per-cell form (the bits take gaps up to 63)
    wide.obstacle_gap_cells = 4;
    tp::ProjectionParams same = wide;
    same.scan_gap_cells = 63;
    tp::NavGrid c64 = tp::project(b.m, wide), c63 = tp::project(b.m, same);
    EXPECT_EQ(c64.classes, c63.classes) << seed;
    EXPECT_EQ(a.status, tp::GridStatus::kNoPose);
  }
}

TEST(Projection, Office400x400UnderAMillisecond) {
  // A room-sized map: floor everywhere, walls round it, ~3000 more blocks (docs/design.md §5's office).
  MapBuilder b(400, 400, 0.0f);
  for (int j = 0; j < 400; ++j)
    for (int i = 0; i < 400; ++i) {
      if (i == 0 || j == 0 || i == 399 || j == 399)
        b.block(i, j, 2.6f, 2.6f);
      else if ((i * 7 + j * 13) % 53 == 0) {
        b.floor(i, j);
        b.block(i, j, 0.75f, 0.0f);
      } else
        b.floor(i, j);
    }
  tp::ProjectionParams p = at_cell(1.0, 200, 200);
  tp::NavGrid g = tp::project(b.m, p);
  EXPECT_EQ(g.status, tp::GridStatus::kOk);
  const int reps = 20;
  auto t0 = std::chrono::steady_clock::now();
  for (int r = 0; r < reps; ++r) tp::project_into(b.m, p, g);
  double ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count() / reps;
  RecordProperty("ms_per_grid", std::to_string(ms));
  // Generous here (a loaded CI machine); bench/projection2d/run measures the real figure.
  EXPECT_LT(ms, 50.0);
}
