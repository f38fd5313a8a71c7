// NAV_GRID codec: MRPT reads our grid as it is, and the message fits one datagram.
#include "nav_grid_codec.h"

#include <gtest/gtest.h>

namespace tp = tiltmap::projection2d;

namespace {
tp::NavGrid sample_grid(int w, int h) {
  tp::NavGrid g;
  g.resolution_m = 0.05;
  g.x_min_m = -1.0;
  g.y_min_m = 2.0;
  g.width = w;
  g.height = h;
  g.classes.assign(static_cast<size_t>(w) * h, tp::kFree);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      int8_t c = tp::kFree;
      if (x == 0 || y == 0)
        c = tp::kObstacle;
      else if (x > w - 5)
        c = tp::kUnknown;
      else if (x > 10 && x < 20 && y > 10 && y < 20)
        c = tp::kNegative;
      g.classes[static_cast<size_t>(y) * w + x] = c;
    }
  for (int8_t c : g.classes) ++g.counts[static_cast<size_t>(c)];
  return g;
}
}  // namespace

TEST(NavGridCodec, MrptReadsTheClassesAsOccupancy) {
  tp::NavGrid g = sample_grid(40, 30);
  auto map = tp::to_occupancy_grid(g);
  EXPECT_EQ(map.getSizeX(), 40u);
  EXPECT_EQ(map.getSizeY(), 30u);
  EXPECT_NEAR(map.getXMin(), -1.0, 1e-6);
  EXPECT_NEAR(map.getYMin(), 2.0, 1e-6);
  EXPECT_NEAR(map.getResolution(), 0.05, 1e-7);
  EXPECT_GT(map.getCell(5, 5), 0.95f);    // free
  EXPECT_LT(map.getCell(0, 5), 0.05f);    // obstacle
  EXPECT_LT(map.getCell(15, 15), 0.05f);  // negative obstacle
  EXPECT_NEAR(map.getCell(38, 5), 0.5f, 0.01f);
  // World coordinates: the centre of cell (15, 15).
  EXPECT_LT(map.getPos(-1.0 + 15.5 * 0.05, 2.0 + 15.5 * 0.05), 0.05f);
}

TEST(NavGridCodec, MessageRoundTrip) {
  tp::NavGrid g = sample_grid(400, 400);
  tp::ProjectionParams p;
  auto msg = tp::make_nav_grid_message(g, p, 7, 123456);
  EXPECT_EQ(msg.snapshot_seq, 7);
  EXPECT_EQ(msg.utime, 123456);
  EXPECT_LE(msg.getEncodedSize(), 16 * 1024);
  auto d = tp::decode_nav_grid_message(msg);
  EXPECT_EQ(d.grid.classes, g.classes);
  EXPECT_EQ(d.grid.counts, g.counts);
  for (int y = 0; y < 400; y += 7)
    for (int x = 0; x < 400; x += 3)
      EXPECT_NEAR(d.occupancy.getCell(x, y), tp::occupancy_of(g.classes[y * 400 + x]), 0.01f);
  auto raw = tp::make_nav_grid_message(g, p, 7, 123456, false);
  EXPECT_EQ(tp::decode_nav_grid_message(raw).grid.classes, g.classes);
}

TEST(NavGridCodec, HostileMessagesThrow) {
  tp::NavGrid g = sample_grid(20, 20);
  auto msg = tp::make_nav_grid_message(g, tp::ProjectionParams{}, 1, 1);
  auto bad = msg;
  bad.width = 21;
  EXPECT_THROW(tp::decode_nav_grid_message(bad), tp::NavGridError);
  bad = msg;
  bad.classes[3] ^= 0x55;
  EXPECT_THROW(tp::decode_nav_grid_message(bad), tp::NavGridError);
  bad = msg;
  bad.n_mrpt_bytes = 5;
  EXPECT_THROW(tp::decode_nav_grid_message(bad), tp::NavGridError);
  bad = tp::make_nav_grid_message(g, tp::ProjectionParams{}, 1, 1, false);
  bad.mrpt_gridmap.assign(100, 0x42);
  bad.n_mrpt_bytes = 100;
  EXPECT_THROW(tp::decode_nav_grid_message(bad), tp::NavGridError);
  bad.encoding = 9;
  EXPECT_THROW(tp::decode_nav_grid_message(bad), tp::NavGridError);
}

TEST(NavGridCodec, AMessageWithoutMrptsGridGetsOneFromItsClasses) {
  // A projection stage that sends only the class raster (tools/examples/projection_floor.py).
  tp::NavGrid g = sample_grid(40, 30);
  for (bool compress : {true, false}) {
    auto msg = tp::make_nav_grid_message(g, tp::ProjectionParams{}, 1, 1, compress);
    auto full = tp::decode_nav_grid_message(msg);
    EXPECT_FALSE(full.occupancy_from_classes);
    msg.mrpt_gridmap.clear();
    msg.n_mrpt_bytes = 0;
    auto d = tp::decode_nav_grid_message(msg);
    EXPECT_TRUE(d.occupancy_from_classes);
    EXPECT_EQ(d.grid.classes, g.classes);
    ASSERT_EQ(d.occupancy.getSizeX(), full.occupancy.getSizeX());
    ASSERT_EQ(d.occupancy.getSizeY(), full.occupancy.getSizeY());
    for (int y = 0; y < 30; ++y)
      for (int x = 0; x < 40; ++x) EXPECT_EQ(d.occupancy.getCell(x, y), full.occupancy.getCell(x, y));
  }
}
