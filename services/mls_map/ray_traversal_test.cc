#include "ray_traversal.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <random>
#include <set>
#include <utility>
#include <vector>

using tiltmap::mls::traverse_cells;

namespace {

struct Visit {
  int64_t i, j;
  double t0, t1;
};

std::vector<Visit> walk(double ox, double oy, double px, double py) {
  std::vector<Visit> out;
  traverse_cells(ox, oy, px, py, [&](int64_t i, int64_t j, double t0, double t1) {
    out.push_back({i, j, t0, t1});
    return true;
  });
  return out;
}

// Exact reference: the segment meets the open cell with a positive length (Liang-Barsky clip).
double length_in_cell(double ox, double oy, double px, double py, int64_t i, int64_t j) {
  double t0 = 0, t1 = 1;
  const double d[2] = {px - ox, py - oy}, o[2] = {ox, oy};
  const double lo[2] = {static_cast<double>(i), static_cast<double>(j)};
  for (int a = 0; a < 2; ++a) {
    if (d[a] == 0) {
      if (o[a] < lo[a] || o[a] >= lo[a] + 1) return 0;
      continue;
    }
    double ta = (lo[a] - o[a]) / d[a], tb = (lo[a] + 1 - o[a]) / d[a];
    if (ta > tb) std::swap(ta, tb);
    t0 = std::max(t0, ta);
    t1 = std::min(t1, tb);
  }
  return std::max(0.0, t1 - t0);
}

}  // namespace

TEST(RayTraversal, AlongARow) {
  auto v = walk(0.5, 3.5, 9.25, 3.5);
  ASSERT_EQ(v.size(), 10u);
  for (size_t k = 0; k < v.size(); ++k) {
    EXPECT_EQ(v[k].i, static_cast<int64_t>(k));
    EXPECT_EQ(v[k].j, 3);
  }
  EXPECT_DOUBLE_EQ(v.front().t0, 0.0);
  EXPECT_DOUBLE_EQ(v.back().t1, 1.0);
  EXPECT_NEAR(v[0].t1, 0.5 / 8.75, 1e-12);
}

TEST(RayTraversal, SameCell) {
  auto v = walk(2.1, 2.2, 2.9, 2.8);
  ASSERT_EQ(v.size(), 1u);
  EXPECT_EQ(v[0].i, 2);
  EXPECT_EQ(v[0].j, 2);
}

TEST(RayTraversal, NegativeDirectionAndNegativeCells) {
  auto v = walk(1.5, 0.5, -2.5, 0.5);
  ASSERT_EQ(v.size(), 5u);
  EXPECT_EQ(v.front().i, 1);
  EXPECT_EQ(v.back().i, -3);
}

TEST(RayTraversal, ExactDiagonalThroughCornersStaysFourConnected) {
  auto v = walk(0.5, 0.5, 4.5, 4.5);
  ASSERT_EQ(v.size(), 9u);  // |di| + |dj| + 1
  for (size_t k = 1; k < v.size(); ++k) EXPECT_EQ(std::abs(v[k].i - v[k - 1].i) + std::abs(v[k].j - v[k - 1].j), 1);
  EXPECT_EQ(v.back().i, 4);
  EXPECT_EQ(v.back().j, 4);
}

TEST(RayTraversal, VisitsExactlyTheCellsTheSegmentCrosses) {
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> u(-20.0, 20.0);
  for (int trial = 0; trial < 2000; ++trial) {
    const double ox = u(rng), oy = u(rng), px = u(rng), py = u(rng);
    auto v = walk(ox, oy, px, py);
    std::set<std::pair<int64_t, int64_t>> visited;
    double total = 0;
    for (size_t k = 0; k < v.size(); ++k) {
      visited.insert({v[k].i, v[k].j});
      total += v[k].t1 - v[k].t0;
      if (k) {
        EXPECT_DOUBLE_EQ(v[k].t0, v[k - 1].t1);
      }
      // A cell visited with a real length is really crossed, and for as long as the DDA says.
      if (v[k].t1 - v[k].t0 > 1e-9) {
        EXPECT_NEAR(length_in_cell(ox, oy, px, py, v[k].i, v[k].j), v[k].t1 - v[k].t0, 1e-9);
      }
    }
    EXPECT_NEAR(total, 1.0, 1e-9);
    EXPECT_EQ(visited.size(), v.size()) << "a cell visited twice";
    EXPECT_EQ(v.front().i, static_cast<int64_t>(std::floor(ox)));
    EXPECT_EQ(v.back().i, static_cast<int64_t>(std::floor(px)));
    EXPECT_EQ(v.back().j, static_cast<int64_t>(std::floor(py)));
    // Every cell the segment crosses with a positive length is visited: none skipped.
    const int64_t i0 = static_cast<int64_t>(std::floor(std::min(ox, px))),
                  i1 = static_cast<int64_t>(std::floor(std::max(ox, px)));
    const int64_t j0 = static_cast<int64_t>(std::floor(std::min(oy, py))),
                  j1 = static_cast<int64_t>(std::floor(std::max(oy, py)));
    for (int64_t j = j0; j <= j1; ++j)
      for (int64_t i = i0; i <= i1; ++i)
        if (length_in_cell(ox, oy, px, py, i, j) > 1e-9) {
          EXPECT_TRUE(visited.count({i, j})) << i << "," << j;
        }
  }
}
