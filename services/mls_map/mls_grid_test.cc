#include "mls_grid.h"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <random>
#include <vector>

#include "ray_traversal.h"

using namespace tiltmap::mls;

namespace {

constexpr float kVar = 1e-4f;  // (10 mm)²

Options small_grid() {
  Options o;
  o.cell_size_m = 0.05;
  o.length_of_grid = 200;
  o.width_of_grid = 200;
  o.origin_x_m = 0.0;
  o.origin_y_m = 0.0;
  return o;
}

void beam(MlsGrid& g, float ox, float oy, float oz, float px, float py, float pz, float var = kVar) {
  const float o[3] = {ox, oy, oz}, p[3] = {px, py, pz};
  ASSERT_EQ(g.insert(o, p, var), Reject::kNone);
}

std::vector<Block> blocks_of(const MlsGrid& g, int64_t i, int64_t j) {
  std::vector<Block> out;
  const Cell* c = g.cell(i, j);
  if (!c) return out;
  for (int32_t k = c->head; k != kNone; k = g.block(k).next) out.push_back(g.block(k));
  return out;
}

// A wall column in cell (40, 0) spanning z 0..1, built by horizontal beams from x = 0.525.
void build_wall(MlsGrid& g) {
  for (int k = 0; k <= 100; ++k) {
    const float z = 0.01f * k;
    beam(g, 0.525f, 0.025f, z, 2.025f, 0.025f, z);
  }
}

}  // namespace

TEST(MlsGrid, WallBecomesOneVerticalBlock) {
  MlsGrid g(small_grid());
  build_wall(g);
  auto b = blocks_of(g, 40, 0);
  ASSERT_EQ(b.size(), 1u);
  EXPECT_EQ(b[0].kind(), kVertical);
  EXPECT_NEAR(b[0].bottom, 0.0f, 1e-6f);
  EXPECT_FLOAT_EQ(b[0].top, 1.0f);
  EXPECT_EQ(b[0].hits(), 101u);
  EXPECT_NEAR(b[0].x, 2.025f, 1e-5);
  EXPECT_EQ(g.block_count(), 1u);
  // Cells the beams crossed are observed over the band they crossed; one beyond is not.
  ASSERT_NE(g.cell(20, 0), nullptr);
  EXPECT_TRUE(g.cell(20, 0)->observed());
  EXPECT_EQ(g.cell(20, 0)->observed_lo_mm, 0);
  EXPECT_GE(g.cell(20, 0)->observed_hi_mm, 1000);  // rounded outwards, by at most 1 mm
  EXPECT_LE(g.cell(20, 0)->observed_hi_mm, 1001);
  EXPECT_FALSE(g.cell(41, 0)->observed());
  EXPECT_FALSE(g.cell(20, 1)->observed());
}

TEST(MlsGridCarve, CutTop) {
  MlsGrid g(small_grid());
  build_wall(g);
  beam(g, 0.525f, 0.025f, 1.0f, 2.525f, 0.025f, 1.0f);  // passes through the wall's top
  auto b = blocks_of(g, 40, 0);
  ASSERT_EQ(b.size(), 1u);
  EXPECT_NEAR(b[0].bottom, 0.0f, 1e-6f);
  EXPECT_NEAR(b[0].top, 1.0f - 0.05f / 8, 1e-6);  // hole of diameter cell/4 around the beam
  EXPECT_LE(b[0].z, b[0].top);
  EXPECT_EQ(g.stats().blocks_cut, 1);
}

TEST(MlsGridCarve, CutBottom) {
  MlsGrid g(small_grid());
  build_wall(g);
  const float bottom = blocks_of(g, 40, 0)[0].bottom;
  beam(g, 0.525f, 0.025f, bottom, 2.525f, 0.025f, bottom);
  auto b = blocks_of(g, 40, 0);
  ASSERT_EQ(b.size(), 1u);
  EXPECT_NEAR(b[0].bottom, bottom + 0.05f / 8, 1e-6);
  EXPECT_FLOAT_EQ(b[0].top, 1.0f);
}

// A noisy long reading (its hit 4.5 cm, 2.25σ, behind the wall) enters the wall's cell before its
// carve stop (6 cm short of the hit), but the wall block itself, at its hits' mean, lies beyond
// the stop: the wall keeps its hits.  One far beyond cuts it as before.
TEST(MlsGridCarve, NoisyLongReadingDoesNotCutTheWallItPassedThrough) {
  MlsGrid g(small_grid());
  build_wall(g);
  const float sigma2 = 4e-4f;  // (20 mm)²
  beam(g, 0.525f, 0.025f, 0.5f, 2.07f, 0.025f, 0.5f, sigma2);
  auto b = blocks_of(g, 40, 0);
  ASSERT_EQ(b.size(), 1u);
  EXPECT_FLOAT_EQ(b[0].bottom, 0.0f);
  EXPECT_FLOAT_EQ(b[0].top, 1.0f);
  EXPECT_EQ(g.stats().blocks_split, 0);
  beam(g, 0.525f, 0.025f, 0.5f, 2.5f, 0.025f, 0.5f, sigma2);
  EXPECT_EQ(blocks_of(g, 40, 0).size(), 2u);
  EXPECT_EQ(g.stats().blocks_split, 1);
}

TEST(MlsGridCarve, SplitInTheMiddle) {
  MlsGrid g(small_grid());
  build_wall(g);
  beam(g, 0.525f, 0.025f, 0.5f, 2.525f, 0.025f, 0.5f);
  auto b = blocks_of(g, 40, 0);
  ASSERT_EQ(b.size(), 2u);
  EXPECT_NEAR(b[0].bottom, 0.0f, 1e-6f);
  EXPECT_NEAR(b[0].top, 0.5f - 0.00625f, 1e-6);
  EXPECT_NEAR(b[1].bottom, 0.5f + 0.00625f, 1e-6);
  EXPECT_FLOAT_EQ(b[1].top, 1.0f);
  EXPECT_EQ(b[0].kind(), kVertical);
  EXPECT_EQ(b[1].kind(), kVertical);
  EXPECT_EQ(b[0].hits() + b[1].hits(), 101u);
  EXPECT_EQ(g.stats().blocks_split, 1);
  // A beam ending in the hole joins neither piece's carve and merges them back (< 2 cells apart).
  beam(g, 0.525f, 0.025f, 0.5f, 2.025f, 0.025f, 0.5f);
  b = blocks_of(g, 40, 0);
  ASSERT_EQ(b.size(), 1u);
  EXPECT_FLOAT_EQ(b[0].top, 1.0f);
}

TEST(MlsGridCarve, FlatPatchCrossedIsDeletedButNotWhenPassedOver) {
  MlsGrid g(small_grid());
  beam(g, 2.275f, 0.025f, 2.0f, 2.275f, 0.025f, 0.3f);  // a patch at z = 0.3 in cell (45, 0)
  auto b = blocks_of(g, 45, 0);
  ASSERT_EQ(b.size(), 1u);
  EXPECT_EQ(b[0].kind(), kHorizontal);
  // A horizontal beam 1 cm over the patch passes it: the patch stays.
  beam(g, 0.525f, 0.025f, 0.31f, 4.025f, 0.025f, 0.31f);
  EXPECT_EQ(blocks_of(g, 45, 0).size(), 1u);
  // A beam descending through z = 0.3 inside cell 45 (z(x) = 1 - (x - 0.525) / 2.5) deletes it.
  beam(g, 0.525f, 0.025f, 1.0f, 3.025f, 0.025f, 0.0f);
  EXPECT_EQ(blocks_of(g, 45, 0).size(), 0u);
  EXPECT_EQ(g.stats().blocks_deleted, 1);
}

TEST(MlsGridCarve, VerticalBlockShorterThanACellAfterTheCutIsDeleted) {
  MlsGrid g(small_grid());
  for (int k = 0; k <= 6; ++k) beam(g, 0.525f, 0.025f, 0.01f * k, 2.025f, 0.025f, 0.01f * k);
  auto b = blocks_of(g, 40, 0);
  ASSERT_EQ(b.size(), 1u);
  ASSERT_EQ(b[0].kind(), kVertical);
  ASSERT_LT(b[0].height(), 0.075f);
  ASSERT_GT(b[0].height(), 0.055f);
  const float mid = 0.5f * (b[0].bottom + b[0].top);
  beam(g, 0.525f, 0.025f, mid, 2.525f, 0.025f, mid);  // splits it into two stubs < a cell
  EXPECT_EQ(blocks_of(g, 40, 0).size(), 0u);
  EXPECT_EQ(g.block_count(), 1u);  // only the new hit at x = 2.525
}

TEST(MlsGridCarve, TheBeamNeverCarvesTheBlockItEndsIn) {
  MlsGrid g(small_grid());
  build_wall(g);
  // A beam ending in the wall's cell, sloping through the wall's band there, leaves it whole.
  beam(g, 0.525f, 0.025f, 0.2f, 2.03f, 0.025f, 0.6f);
  auto b = blocks_of(g, 40, 0);
  ASSERT_EQ(b.size(), 1u);
  EXPECT_NEAR(b[0].bottom, 0.0f, 1e-6f);
  EXPECT_FLOAT_EQ(b[0].top, 1.0f);
}

TEST(MlsGridPoint, KalmanUpdateOfAHorizontalPatch) {
  MlsGrid g(small_grid());
  beam(g, 1.025f, 1.025f, 1.0f, 1.025f, 1.025f, 0.0f);
  beam(g, 1.025f, 1.025f, 1.0f, 1.035f, 1.035f, 0.01f);
  auto b = blocks_of(g, 20, 20);
  ASSERT_EQ(b.size(), 1u);
  EXPECT_EQ(b[0].kind(), kHorizontal);
  EXPECT_NEAR(b[0].z, 0.005f, 1e-6);
  EXPECT_NEAR(b[0].x, 1.030f, 1e-6);
  EXPECT_NEAR(b[0].variance, (kVar + 0.002f * 0.002f) / 2, 2e-8);  // z variance of a plumb beam
  EXPECT_EQ(b[0].hits(), 2u);
}

TEST(MlsGridPoint, FarHitMakesANewBlockInHeightOrder) {
  MlsGrid g(small_grid());
  beam(g, 1.025f, 1.025f, 2.0f, 1.025f, 1.025f, 0.75f);  // a table top
  beam(g, 1.5f, 1.025f, 0.3f, 1.025f, 1.025f, 0.0f);     // the floor under it, seen from the side
  auto b = blocks_of(g, 20, 20);
  ASSERT_EQ(b.size(), 2u);
  EXPECT_NEAR(b[0].z, 0.0f, 1e-6);
  EXPECT_NEAR(b[1].z, 0.75f, 1e-6);
}

TEST(MlsGridPoint, TwoBlocksAPointJoinsBecomeOne) {
  MlsGrid g(small_grid());
  beam(g, 1.025f, 1.025f, 2.0f, 1.025f, 1.025f, 0.0f);
  beam(g, 1.025f, 1.025f, 2.0f, 1.025f, 1.025f, 0.08f);  // > a cell above: a second block
  ASSERT_EQ(blocks_of(g, 20, 20).size(), 2u);
  beam(g, 1.6f, 1.025f, 0.04f, 1.03f, 1.025f, 0.04f);  // within a cell of both
  auto b = blocks_of(g, 20, 20);
  ASSERT_EQ(b.size(), 1u);
  EXPECT_EQ(b[0].kind(), kVertical);
  EXPECT_FLOAT_EQ(b[0].bottom, 0.0f);
  EXPECT_FLOAT_EQ(b[0].top, 0.08f);
  EXPECT_EQ(b[0].hits(), 3u);
  EXPECT_EQ(g.stats().blocks_merged, 1);
}

TEST(MlsGridPoint, HorizontalBecomesVerticalBeyondThreeSigma) {
  MlsGrid g(small_grid());
  for (int k = 0; k < 10; ++k) beam(g, 1.025f, 1.025f, 1.0f, 1.025f, 1.025f, 0.0f);
  // Within 3σ of the innovation (3·sqrt(1e-5 + 1e-4) = 31 mm): stays a patch.
  beam(g, 1.025f, 1.025f, 1.0f, 1.025f, 1.025f, 0.02f);
  ASSERT_EQ(blocks_of(g, 20, 20)[0].kind(), kHorizontal);
  // 45 mm: within a cell, beyond 3σ: vertical.
  beam(g, 1.6f, 1.025f, 0.045f, 1.03f, 1.025f, 0.045f);
  auto b = blocks_of(g, 20, 20);
  ASSERT_EQ(b.size(), 1u);
  EXPECT_EQ(b[0].kind(), kVertical);
  EXPECT_NEAR(b[0].top, 0.045f, 1e-6);
  EXPECT_LE(b[0].bottom, 0.002f);
  EXPECT_EQ(g.stats().became_vertical, 1);
}

TEST(MlsGridQuery, Traversability) {
  MlsGrid g(small_grid());
  auto floor_at = [&](int i, int j, float z) {
    beam(g, 0.05f * i + 0.025f, 0.05f * j + 0.025f, 1.0f, 0.05f * i + 0.025f, 0.05f * j + 0.025f, z);
  };
  floor_at(50, 50, 0.0f);
  for (int di = -1; di <= 1; ++di) floor_at(50 + di, 51, 0.05f);  // 3 neighbours within 10 cm
  floor_at(49, 50, 0.0f);                                         // 4
  const Block& centre = g.block(g.cell(50, 50)->head);
  EXPECT_FALSE(g.traversable(50, 50, centre));
  floor_at(51, 50, 0.15f);  // a step too high does not count
  EXPECT_FALSE(g.traversable(50, 50, g.block(g.cell(50, 50)->head)));
  floor_at(49, 49, -0.09f);  // 5
  EXPECT_TRUE(g.traversable(50, 50, g.block(g.cell(50, 50)->head)));
}

TEST(MlsGridInput, HostilePointsAreCountedAndChangeNothing) {
  MlsGrid g(small_grid());
  const float nan = std::numeric_limits<float>::quiet_NaN(), inf = std::numeric_limits<float>::infinity();
  const float ok[3] = {1.0f, 1.0f, 1.0f};
  const float bad_nan[3] = {1.0f, nan, 0.0f}, bad_inf[3] = {inf, 1.0f, 0.0f};
  const float far_away[3] = {1e6f, 1.0f, 0.0f}, too_high[3] = {1.0f, 1.0f, 1e4f};
  const float long_ray[3] = {1.0f + 29.0f, 1.0f + 29.0f, 0.0f};
  const float outside[3] = {-200.0f, 1.0f, 0.0f};
  EXPECT_EQ(g.insert(ok, bad_nan, kVar), Reject::kNonFinite);
  EXPECT_EQ(g.insert(bad_inf, ok, kVar), Reject::kNonFinite);
  EXPECT_EQ(g.insert(ok, ok, 0.0f), Reject::kVariance);
  EXPECT_EQ(g.insert(ok, ok, -1.0f), Reject::kVariance);
  EXPECT_EQ(g.insert(ok, ok, nan), Reject::kVariance);
  EXPECT_EQ(g.insert(ok, too_high, kVar), Reject::kBounds);
  EXPECT_EQ(g.insert(ok, far_away, kVar), Reject::kRange);
  EXPECT_EQ(g.insert(ok, long_ray, kVar), Reject::kRange);
  const float o2[3] = {-190.0f, 1.0f, 0.0f};
  EXPECT_EQ(g.insert(o2, outside, kVar), Reject::kBounds);
  EXPECT_EQ(g.stats().points_in, 9);
  EXPECT_EQ(g.stats().rejected_nonfinite, 2);
  EXPECT_EQ(g.stats().rejected_variance, 3);
  EXPECT_EQ(g.stats().rejected_bounds, 2);
  EXPECT_EQ(g.stats().rejected_range, 2);
  EXPECT_EQ(g.block_count(), 0u);
  int64_t i0, j0, i1, j1;
  EXPECT_FALSE(g.touched_range(i0, j0, i1, j1));
}

TEST(MlsGridStorage, GrowsBeyondTheInitialExtentInTiles) {
  MlsGrid g(small_grid());  // 200 x 200 cells from (0, 0)
  const size_t empty = g.memory_bytes();
  beam(g, -3.0f, -3.0f, 1.0f, -3.2f, -3.1f, 0.0f);  // outside the initial extent, inside the growth
  EXPECT_EQ(g.block_count(), 1u);
  EXPECT_NE(g.cell(g.cell_i(-3.2), g.cell_j(-3.1)), nullptr);
  EXPECT_LT(g.cell_i(-3.2), 0);
  // One or two tiles (12 KiB each), not the bounding box of the whole grid.
  EXPECT_LT(g.memory_bytes() - empty, 200000u);
  EXPECT_EQ(g.cell(150, 150), nullptr);
}

TEST(MlsGridStorage, SteadyStateReusesFreedBlocks) {
  MlsGrid g(small_grid());
  for (int round = 0; round < 50; ++round) {
    build_wall(g);
    beam(g, 0.525f, 0.025f, 0.5f, 2.525f, 0.025f, 0.5f);
  }
  const size_t bytes = g.memory_bytes();
  for (int round = 0; round < 200; ++round) {
    build_wall(g);
    beam(g, 0.525f, 0.025f, 0.5f, 2.525f, 0.025f, 0.5f);
  }
  EXPECT_EQ(g.memory_bytes(), bytes);
}

TEST(MlsGridStorage, TileCapRefusesNewAreaButKeepsMapping) {
  Options o = small_grid();
  o.max_tiles = 3;
  MlsGrid g(o);
  beam(g, 1.0f, 1.0f, 1.0f, 1.2f, 1.1f, 0.0f);  // one tile
  const float far_o[3] = {1.0f, 1.0f, 1.0f}, far_p[3] = {9.0f, 9.0f, 0.0f};
  EXPECT_EQ(g.insert(far_o, far_p, kVar), Reject::kMemory);  // would need many new tiles
  EXPECT_EQ(g.stats().rejected_memory, 1);
  beam(g, 1.0f, 1.0f, 1.0f, 1.3f, 1.2f, 0.0f);  // inside the allocated tile: still mapped
  EXPECT_LE(g.memory_bytes(), sizeof(MlsGrid) + 3 * kTileCells * sizeof(Cell) + 4096 * sizeof(Block) + 4096);
}

// The insertion's specialised stepping (fixed point, tile offsets, no end guard) visits exactly the
// cells the reference traversal does: random rays of every direction and length, across tile
// edges and into negative cells, each on an empty map, compared by the cells left observed.
TEST(MlsGrid, InsertionVisitsExactlyTheReferenceTraversalsCells) {
  std::mt19937 rng(7);
  std::uniform_real_distribution<float> pos(-3.0f, 3.0f), height(-1.0f, 2.0f);
  Options o = small_grid();
  o.origin_x_m = -5.0;
  o.origin_y_m = -5.0;
  for (int k = 0; k < 3000; ++k) {
    MlsGrid g(o);
    const float a[3] = {pos(rng), pos(rng), height(rng)};
    float b[3] = {pos(rng), pos(rng), height(rng)};
    if (k % 10 == 0) b[1] = a[1];  // along a row
    if (k % 10 == 1) b[0] = a[0];  // along a column
    if (k % 10 == 2) {
      b[0] = a[0] + 1.6f;
      b[1] = a[1] + 1.6f;
    }  // diagonal
    if (k % 10 == 3) {
      b[0] = 0.05f * std::round(b[0] / 0.05f);
    }  // ends on a cell edge
    ASSERT_EQ(g.insert(a, b, kVar), Reject::kNone);
    const double dx = b[0] - a[0], dy = b[1] - a[1], dz = b[2] - a[2];
    const double len = std::sqrt(dx * dx + dy * dy + dz * dz);
    const double back = 1.0 - o.boundary_epsilon_m / len, inv = 1.0 / o.cell_size_m;
    const double fox = (a[0] - o.origin_x_m) * inv, foy = (a[1] - o.origin_y_m) * inv;
    std::vector<std::pair<int64_t, int64_t>> want;
    traverse_cells(fox, foy, fox + back * dx * inv, foy + back * dy * inv, [&](int64_t i, int64_t j, double, double) {
      want.emplace_back(i, j);
      return true;
    });
    size_t observed = 0;
    for (const auto& [i, j] : want) {
      const Cell* c = g.cell(i, j);
      ASSERT_TRUE(c && c->observed()) << "ray " << k << " cell " << i << "," << j;
    }
    int64_t i0, j0, i1, j1;
    ASSERT_TRUE(g.touched_range(i0, j0, i1, j1));
    for (int64_t j = j0; j <= j1; ++j)
      for (int64_t i = i0; i <= i1; ++i)
        if (const Cell* c = g.cell(i, j); c && c->observed()) ++observed;
    ASSERT_EQ(observed, want.size()) << "ray " << k;
    EXPECT_EQ(g.stats().traversal_end_mismatch, 0);
  }
}
