#include "tiltmap/seq_gaps.h"

#include <gtest/gtest.h>

#include <cstdint>
#include <limits>

TEST(SeqGaps, CountsTheNumbersSkippedPerSource) {
  tiltmap::SeqGaps g;
  EXPECT_EQ(g.note("sync", 10), 0);  // first: nothing known before it
  EXPECT_EQ(g.note("sync", 11), 0);
  EXPECT_EQ(g.note("sync", 15), 3);   // 12, 13, 14 never came
  EXPECT_EQ(g.note("devsim", 1), 0);  // another stream
  EXPECT_EQ(g.note("devsim", 3), 1);
  EXPECT_EQ(g.note("sync", 16), 0);
}

TEST(SeqGaps, ARestartIsNotALoss) {
  tiltmap::SeqGaps g;
  g.note("", 500);
  EXPECT_EQ(g.note("", 3), 0);  // numbering back: restarted
  EXPECT_EQ(g.note("", 4), 0);
  EXPECT_EQ(g.note("", 4 + tiltmap::SeqGaps::kRestart + 2), 0);  // far ahead: restarted
  EXPECT_EQ(g.note("", 4 + tiltmap::SeqGaps::kRestart + 4), 1);
  EXPECT_EQ(g.note("", 4 + tiltmap::SeqGaps::kRestart + 4), 0);  // a repeat
}

TEST(SeqGaps, ManySourcesStayBounded) {
  tiltmap::SeqGaps g;
  for (int k = 0; k < 1000; ++k) EXPECT_EQ(g.note("s" + std::to_string(k), 1), 0);
  EXPECT_EQ(g.note("s999", 3), 1);
}

TEST(SeqGaps, HostileNumbersNeitherOverflowNorCountBackwards) {
  tiltmap::SeqGaps g;
  constexpr int64_t kMin = std::numeric_limits<int64_t>::min(), kMax = std::numeric_limits<int64_t>::max();
  EXPECT_EQ(g.note("x", kMin), 0);
  EXPECT_EQ(g.note("x", kMax), 0);  // a jump of 2^64 - 1: a restart, not a loss (nor a negative)
  EXPECT_EQ(g.note("x", kMin), 0);
  EXPECT_EQ(g.note("x", kMin + 3), 2);
  EXPECT_EQ(g.note("x", -1), 0);
}
