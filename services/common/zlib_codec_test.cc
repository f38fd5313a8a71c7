#include "tiltmap/zlib_codec.h"

#include <gtest/gtest.h>

TEST(Zlib, RoundTripAndLimits) {
  std::vector<uint8_t> data(100000);
  for (size_t i = 0; i < data.size(); ++i) data[i] = static_cast<uint8_t>(i % 7);
  auto packed = tiltmap::zlib_compress(data.data(), data.size());
  EXPECT_LT(packed.size(), data.size() / 10);
  EXPECT_EQ(tiltmap::zlib_decompress(packed.data(), packed.size(), 1 << 20), data);
  EXPECT_THROW(tiltmap::zlib_decompress(packed.data(), packed.size(), 1000), std::runtime_error);
  EXPECT_THROW(tiltmap::zlib_decompress(packed.data(), packed.size() / 2, 1 << 20), std::runtime_error);
  std::vector<uint8_t> junk = {1, 2, 3, 4, 5};
  EXPECT_THROW(tiltmap::zlib_decompress(junk.data(), junk.size(), 1 << 20), std::runtime_error);
}
