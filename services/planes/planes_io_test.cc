#include "planes_io.h"

#include <gtest/gtest.h>

#include <cstdio>
#include <fstream>

namespace tp = tiltmap::planes;

TEST(PlanesIo, JsonHasTheDesignKeys) {
  tp::PlaneResult r;
  tp::Plane p;
  p.id = 0;
  p.point = {1, 2, 0};
  p.normal = {0, 0, 1};
  p.inliers = {3, 4, 7};
  p.rms_m = 0.002;
  p.label = tp::Label::kFloor;
  p.min_u = -1;
  p.max_u = 1;
  p.min_v = -2;
  p.max_v = 2;
  r.planes.push_back(p);
  r.leftover = {0, 1, 2};
  auto m = tp::to_plane_list(r, 8);
  EXPECT_EQ(m.nplanes, 1);
  EXPECT_EQ(m.nleftover, 3);
  EXPECT_EQ(m.planes[0].ninliers, 3);
  std::string j = tp::planes_json(m);
  for (const char* key : {"\"id\": 0", "\"point\": [1, 2, 0]", "\"normal\": [0, 0, 1]", "\"inliers\": [3, 4, 7]",
                          "\"rms\": 0.002", "\"label\": \"floor\"", "\"extent\": {"})
    EXPECT_NE(j.find(key), std::string::npos) << key << " missing in " << j;
}

TEST(PlanesIo, ReadsBlocksCsvAndRefusesGarbage) {
  std::string path = testing::TempDir() + "/blocks.csv";
  {
    std::ofstream f(path);
    f << "i,j,x,y,z,variance,height,hits,kind,plane\n";
    f << "1,2,0.075,0.125,0.0,1e-4,0,5,h,-1\n";
    f << "3,0,0.175,0.01,2.5,1e-4,2.5,40,v,-1\n";
  }
  tp::MapInput in = tp::read_map_file(path);
  EXPECT_EQ(in.source, "csv");
  ASSERT_EQ(in.body.nblocks, 2);
  auto blocks = tp::blocks_from_list(in.body);
  EXPECT_FALSE(blocks[0].vertical);
  EXPECT_TRUE(blocks[1].vertical);
  EXPECT_FLOAT_EQ(blocks[1].height, 2.5f);
  std::string junk = testing::TempDir() + "/junk.bin";
  std::ofstream(junk) << "this is not a map";
  EXPECT_THROW(tp::read_map_file(junk), tp::InputError);
  EXPECT_THROW(tp::read_map_file(testing::TempDir() + "/missing"), tp::InputError);
}
