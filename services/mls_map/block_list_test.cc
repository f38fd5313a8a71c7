#include "block_list.h"

#include <gtest/gtest.h>

#include <cmath>

#include "test_room.h"

using namespace tiltmap::mls;

namespace {

Options opts() {
  Options o;
  o.length_of_grid = 100;
  o.width_of_grid = 60;
  o.origin_x_m = 0;
  o.origin_y_m = 0;
  return o;
}

void insert_all(MlsGrid& g, const std::vector<Beam>& beams, size_t from, size_t to) {
  for (size_t k = from; k < to; ++k) g.insert(beams[k].origin, beams[k].point, beams[k].variance);
}

std::vector<uint8_t> bytes_of(const tiltmap_lcm::mls_block_list_t& l) {
  std::vector<uint8_t> out(static_cast<size_t>(l.getEncodedSize()));
  l.encode(out.data(), 0, static_cast<int>(out.size()));
  return out;
}

void expect_same_map(const tiltmap_lcm::mls_block_list_t& a, const tiltmap_lcm::mls_block_list_t& b, float tol) {
  ASSERT_EQ(a.nblocks, b.nblocks);
  ASSERT_EQ(a.ncells, b.ncells);
  for (int k = 0; k < a.nblocks; ++k) {
    ASSERT_EQ(a.cell_i[k], b.cell_i[k]);
    ASSERT_EQ(a.cell_j[k], b.cell_j[k]);
    ASSERT_EQ(a.kind[k], b.kind[k]);
    ASSERT_EQ(a.hits[k], b.hits[k]);
    ASSERT_NEAR(a.z[k], b.z[k], tol);
    ASSERT_NEAR(a.height[k], b.height[k], tol);
    ASSERT_NEAR(a.x[k], b.x[k], tol);
  }
}

}  // namespace

TEST(BlockList, RoomSnapshotHasTheRoomsLevels) {
  MlsGrid g(opts());
  auto beams = test_room::room_beams();
  insert_all(g, beams, 0, beams.size());
  auto l = to_block_list(g, nullptr);
  ASSERT_GT(l.nblocks, 500);
  ASSERT_EQ(l.ncells, l.ni * l.nj);
  int floor = 0, table = 0, wall = 0, other = 0;
  for (int k = 0; k < l.nblocks; ++k) {
    if (l.kind[k] == kHorizontal && std::fabs(l.z[k]) < 0.005)
      ++floor;
    else if (l.kind[k] == kHorizontal && std::fabs(l.z[k] - 0.75) < 0.005)
      ++table;
    else if (std::fabs(l.x[k] - 3.0) < 0.05)
      ++wall;
    else
      ++other;
  }
  EXPECT_GT(floor, 300);
  EXPECT_GT(table, 50);
  EXPECT_GT(wall, 10);
  EXPECT_LE(other, l.nblocks / 100) << "blocks on no true surface";
  for (int k = 0; k < l.nblocks && getenv("MLS_DUMP"); ++k)
    printf("%d %d x=%.3f y=%.3f z=%.3f h=%.3f kind=%d hits=%d\n", l.cell_i[k], l.cell_j[k], l.x[k], l.y[k], l.z[k],
           l.height[k], l.kind[k], l.hits[k]);
  // Blocks of a cell are consecutive and lowest first.
  for (int k = 1; k < l.nblocks; ++k)
    if (l.cell_i[k] == l.cell_i[k - 1] && l.cell_j[k] == l.cell_j[k - 1]) {
      EXPECT_GT(l.z[k] - l.height[k], l.z[k - 1]);
    }
}

TEST(BlockList, C1ThenC2EqualsC1UnionC2) {
  auto beams = test_room::room_beams();
  MlsGrid all(opts()), split(opts());
  insert_all(all, beams, 0, beams.size());
  insert_all(split, beams, 0, beams.size() / 3);
  insert_all(split, beams, beams.size() / 3, beams.size());
  EXPECT_EQ(bytes_of(to_block_list(all, nullptr)), bytes_of(to_block_list(split, nullptr)));
  // ... also when C1's map went through a checkpoint (the wire form) before C2.
  MlsGrid c1(opts()), restored(opts());
  insert_all(c1, beams, 0, beams.size() / 3);
  load_block_list(to_block_list(c1, nullptr), restored);
  EXPECT_EQ(bytes_of(to_block_list(c1, nullptr)), bytes_of(to_block_list(restored, nullptr)));
  insert_all(restored, beams, beams.size() / 3, beams.size());
  expect_same_map(to_block_list(all, nullptr), to_block_list(restored, nullptr), 2e-6f);
}

TEST(BlockList, MergeOfTwoMaps) {
  auto beams = test_room::room_beams();
  MlsGrid a(opts()), b(opts()), one(opts());
  // Two robots' maps of the two halves of the scans; the merge holds every level of both.
  insert_all(a, beams, 0, beams.size() / 2);
  insert_all(b, beams, beams.size() / 2, beams.size());
  insert_all(one, beams, 0, beams.size());
  a.merge(b);
  auto merged = to_block_list(a, nullptr), whole = to_block_list(one, nullptr);
  EXPECT_NEAR(merged.nblocks, whole.nblocks, whole.nblocks * 0.05);
  int off = 0;
  for (int k = 0; k < merged.nblocks; ++k) {
    const bool floor = std::fabs(merged.z[k]) < 0.01, table = std::fabs(merged.z[k] - 0.75) < 0.01;
    const bool wall = std::fabs(merged.x[k] - 3.0) < 0.05;
    if (!floor && !table && !wall) ++off;
  }
  EXPECT_LE(off, merged.nblocks / 100);
  // Observed bands are united: every cell observed in either map is observed in the merge.
  for (int k = 0; k < whole.ncells; ++k) {
    const int i = whole.min_i + k % whole.ni, j = whole.min_j + k / whole.ni;
    if (!std::isnan(whole.observed_z_min[k])) {
      EXPECT_TRUE(a.cell(i, j) && a.cell(i, j)->observed());
    }
  }
}

TEST(BlockList, RegionAndSections) {
  MlsGrid g(opts());
  auto beams = test_room::room_beams();
  insert_all(g, beams, 0, beams.size());
  CellRegion r;
  ASSERT_TRUE(world_region(g, 1.5, 0.5, 2.2, 1.5, r));
  auto region = to_block_list(g, &r);
  EXPECT_EQ(region.ni, r.i1 - r.i0 + 1);
  for (int k = 0; k < region.nblocks; ++k) {
    EXPECT_GE(region.cell_i[k], r.i0);
    EXPECT_LE(region.cell_i[k], r.i1);
  }
  auto table = horizontal_section(g, 0.75, 0.01);
  EXPECT_GT(table.nblocks, 50);
  for (int k = 0; k < table.nblocks; ++k) EXPECT_NEAR(table.z[k], 0.75, 0.011 + table.height[k]);
  auto cut = vertical_section(g, 0.5, 1.0, 2.9, 1.0);
  bool saw_floor = false, saw_table = false;
  for (int k = 0; k < cut.nblocks; ++k) {
    EXPECT_EQ(cut.cell_j[k], g.cell_j(1.0));
    saw_floor |= std::fabs(cut.z[k]) < 0.01;
    saw_table |= std::fabs(cut.z[k] - 0.75) < 0.01;
  }
  EXPECT_TRUE(saw_floor);
  EXPECT_TRUE(saw_table);
  // Unexplored: behind the wall nothing was observed, in front of the sensor everything was.
  CellRegion all;
  ASSERT_TRUE(full_region(g, all));
  auto bands = observed_bands(g, all);
  EXPECT_EQ(bands.nblocks, 0);
  const int k_seen = static_cast<int>((g.cell_j(0.2) - all.j0) * bands.ni + (g.cell_i(1.6) - all.i0));
  EXPECT_FALSE(std::isnan(bands.observed_z_min[k_seen]));
  EXPECT_LE(bands.observed_z_min[k_seen], 0.01f);
  // Under the table the floor was seen only from the side, and the band covers the floor level.
  int unexplored = 0;
  for (float v : bands.observed_z_min) unexplored += std::isnan(v);
  EXPECT_GT(unexplored, 0);
}

TEST(BlockList, LoadRefusesLies) {
  MlsGrid g(opts());
  auto beams = test_room::room_beams(20, 50);
  insert_all(g, beams, 0, beams.size());
  auto good = to_block_list(g, nullptr);
  MlsGrid target(opts());
  auto expect_refused = [&](tiltmap_lcm::mls_block_list_t l) {
    EXPECT_THROW(load_block_list(l, target), BlockListError);
  };
  auto l = good;
  l.nblocks += 1;
  expect_refused(l);
  l = good;
  l.z[3] = NAN;
  expect_refused(l);
  l = good;
  l.variance[0] = 0;
  expect_refused(l);
  l = good;
  l.height[0] = -1;
  expect_refused(l);
  l = good;
  l.cell_size_m = 0.025;
  expect_refused(l);
  l = good;
  l.cell_i[0] = 1 << 30;
  expect_refused(l);
  l = good;
  l.kind[0] = 7;
  expect_refused(l);
  l = good;
  l.ncells = 3;
  expect_refused(l);
  l = good;
  std::swap(l.cell_i[0], l.cell_i[l.nblocks - 1]);
  std::swap(l.cell_j[0], l.cell_j[l.nblocks - 1]);
  expect_refused(l);
  EXPECT_EQ(target.block_count(), 0u);
  load_block_list(good, target);
  EXPECT_EQ(target.block_count(), g.block_count());
}
