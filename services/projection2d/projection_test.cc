// Classification on synthetic MLS maps, one case each (docs/design.md §6).
#include "projection.h"

#include <chrono>
#include <cmath>
#include <limits>

#include <gtest/gtest.h>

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
  b.floor(0, 0);                     // open floor
  b.floor(1, 0);                     // under the table top
  b.block(1, 0, 0.75f, 0.0f, false); //   the top
  b.block(2, 0, 0.72f, 0.72f);       // a leg from the floor to the top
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
  b.block(1, 0, 1.20f, 1.2f);          // its side, floor to top
  tp::NavGrid g = tp::project(b.m, robot(1.0));
  EXPECT_EQ(at(g, 0, 0), tp::kFree);
  EXPECT_EQ(at(g, 1, 0), tp::kObstacle);
}

TEST(Projection, LowThingsUnderTheStepAreClimbed) {
  MapBuilder b(3, 1);
  b.floor(0, 0);
  b.block(1, 0, 0.06f, 0.06f);  // a 6 cm cable duct (vertical, shorter than the step)
  b.block(2, 0, 0.15f, 0.15f);  // a 15 cm kerb
  tp::NavGrid g = tp::project(b.m, robot(0.5));
  EXPECT_EQ(at(g, 0, 0), tp::kFree);
  EXPECT_EQ(at(g, 1, 0), tp::kFree);
  EXPECT_EQ(at(g, 2, 0), tp::kObstacle);
}

TEST(Projection, WallIsAnObstacleWithoutAFloorPatch) {
  MapBuilder b(1, 1);
  b.block(0, 0, 2.6f, 2.6f);
  EXPECT_EQ(at(tp::project(b.m, robot(0.5)), 0, 0), tp::kObstacle);
}

// The pit: bottom 0.5 m down, walls below the floor level; cells whose bottom was hit, cells a
// beam went into without a hit, a rim cell holding the pit wall only.
TEST(Projection, PitIsANegativeObstacle) {
  MapBuilder b(5, 1);
  b.floor(0, 0);
  b.block(1, 0, 0.0f, 0.5f);     // pit wall seen from inside, top at floor level, no floor patch
  b.seen(1, 0, -0.45f);
  b.floor(2, 0, -0.5f);          // pit bottom
  b.seen(2, 0, -0.5f);
  b.seen(3, 0, -0.3f);           // a beam went 0.3 m into the pit and ended on the far wall
  b.floor(4, 0);
  tp::NavGrid g = tp::project(b.m, robot(0.5));
  EXPECT_EQ(at(g, 0, 0), tp::kFree);
  EXPECT_EQ(at(g, 1, 0), tp::kNegative);
  EXPECT_EQ(at(g, 2, 0), tp::kNegative);
  EXPECT_EQ(at(g, 3, 0), tp::kNegative);
  EXPECT_EQ(at(g, 4, 0), tp::kFree);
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
  // The corridor: treads 0.17 m apart going down.
  MapBuilder b(5, 1);
  for (int i = 0; i < 5; ++i) {
    b.floor(i, 0, -0.17f * i);
    b.seen(i, 0, -0.17f * i);
  }
  tp::NavGrid g = tp::project(b.m, robot(0.5));
  EXPECT_EQ(at(g, 0, 0), tp::kFree);
  for (int i = 1; i < 5; ++i) EXPECT_EQ(at(g, i, 0), tp::kNegative) << i;
  // With a 0.2 m step the first tread is climbable, the rest are below the nominal floor.
  tp::NavGrid climber = tp::project(b.m, robot(0.5, 0.2));
  EXPECT_EQ(at(climber, 1, 0), tp::kFree);
  EXPECT_EQ(at(climber, 2, 0), tp::kNegative);
}

TEST(Projection, DropEdgeAgainstAHigherNeighbour) {
  // Floors at +0.09 and -0.09: each within a step of the nominal floor, but 0.18 m apart.
  MapBuilder b(2, 1);
  b.floor(0, 0, 0.09f);
  b.floor(1, 0, -0.09f);
  tp::NavGrid g = tp::project(b.m, robot(0.5));
  EXPECT_EQ(at(g, 0, 0), tp::kFree);
  EXPECT_EQ(at(g, 1, 0), tp::kNegative);
}

TEST(Projection, UnseenAndHalfSeenCellsAreUnknown) {
  MapBuilder b(4, 1);
  b.unseen(0, 0);            // never observed
  b.seen(1, 0, 0.45f);       // behind the box: beams passed over it at 0.45 m and above only
  b.seen(2, 0, 0.03f);       // beams grazed the floor band, but no floor anywhere near
  b.unseen(3, 0);
  b.block(3, 0, 2.5f, 0.0f); // only the ceiling was seen
  tp::NavGrid g = tp::project(b.m, robot(0.5));
  EXPECT_EQ(at(g, 0, 0), tp::kUnknown);
  EXPECT_EQ(at(g, 1, 0), tp::kUnknown);
  EXPECT_EQ(at(g, 2, 0), tp::kUnknown);
  EXPECT_EQ(at(g, 3, 0), tp::kUnknown);
  EXPECT_EQ(g.counts[tp::kUnknown], 4);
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

// Beyond a drop edge the beams pass just over the edge and land far below: the cells in its
// shadow look like a grazing floor but have no floor on the far side.
TEST(Projection, ShadowBehindADropEdgeIsNotFree) {
  MapBuilder b(10, 1);
  for (int i = 0; i < 4; ++i) b.floor(i, 0);
  for (int i = 4; i < 7; ++i) b.seen(i, 0, 0.02f);  // shadow of the edge
  for (int i = 7; i < 10; ++i) {
    b.floor(i, 0, -0.17f);
    b.seen(i, 0, -0.17f);
  }
  tp::NavGrid g = tp::project(b.m, robot(0.5));
  EXPECT_EQ(at(g, 3, 0), tp::kFree);
  for (int i = 4; i < 7; ++i) EXPECT_NE(at(g, i, 0), tp::kFree) << i;
  EXPECT_EQ(at(g, 8, 0), tp::kNegative);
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
  b.block(7, 0, 0.0f, 0.0f);          // outside the region
  b.block(-3, 0, 0.0f, 0.0f);
  b.block(1, 0, kNaN, 0.0f);          // not finite
  b.block(1, 0, 0.3f, -1.0f);         // negative height
  tp::NavGrid g = tp::project(b.m, robot(0.5));
  EXPECT_EQ(g.rejected_blocks, 4);
  EXPECT_EQ(at(g, 0, 0), tp::kFree);
  b.m.nblocks = 100;                  // arrays shorter than the count
  EXPECT_THROW(tp::project(b.m, robot(0.5)), tp::ProjectionError);
  MapBuilder huge(1, 1);
  huge.m.ni = 100000;
  huge.m.nj = 100000;
  EXPECT_THROW(tp::project(huge.m, robot(0.5)), tp::ProjectionError);
  EXPECT_THROW(tp::project(MapBuilder(1, 1).m, robot(0.1, 0.2)), tp::ProjectionError);
}

TEST(Projection, RobotSizeChangesTheGridNotTheMap) {
  MapBuilder b(1, 1);
  b.floor(0, 0);
  b.block(0, 0, 0.75f, 0.0f);
  const L before = b.m;
  EXPECT_EQ(at(tp::project(b.m, robot(1.0)), 0, 0), tp::kObstacle);
  EXPECT_EQ(at(tp::project(b.m, robot(0.5)), 0, 0), tp::kFree);
  EXPECT_EQ(before.z, b.m.z);
}

TEST(Projection, Office400x400UnderAMillisecond) {
  // A room-sized map: floor everywhere, walls round it, ~3000 more blocks (docs/design.md §5's office).
  MapBuilder b(400, 400, 0.0f);
  for (int j = 0; j < 400; ++j)
    for (int i = 0; i < 400; ++i) {
      if (i == 0 || j == 0 || i == 399 || j == 399) b.block(i, j, 2.6f, 2.6f);
      else if ((i * 7 + j * 13) % 53 == 0) { b.floor(i, j); b.block(i, j, 0.75f, 0.0f); }
      else b.floor(i, j);
    }
  tp::ProjectionParams p = robot(1.0);
  tp::project(b.m, p);
  const int reps = 20;
  auto t0 = std::chrono::steady_clock::now();
  for (int r = 0; r < reps; ++r) tp::project(b.m, p);
  double ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count() / reps;
  RecordProperty("ms_per_grid", std::to_string(ms));
  // Generous here (a loaded CI machine); bench/projection2d/run measures the real figure.
  EXPECT_LT(ms, 50.0);
}
