#include "tiltmap/config.h"

#include <gtest/gtest.h>

using tiltmap::Config;
using tiltmap::ConfigError;

TEST(Config, ReadsNestedTomlAndDefaults) {
  Config c = Config::from_toml_text("cell_size = 50\n[sync]\nalgorithm = 3\nh0 = 1.25\nname = \"x\"\n");
  EXPECT_EQ(c.get_int("cell_size", 0), 50);
  EXPECT_EQ(c.get_int("sync.algorithm", 0), 3);
  EXPECT_DOUBLE_EQ(c.get_double("sync.h0", 0), 1.25);
  EXPECT_DOUBLE_EQ(c.get_double("cell_size", 0), 50.0);  // an integer reads as a number too
  EXPECT_EQ(c.get_string("sync.name", ""), "x");
  EXPECT_EQ(c.get_int("missing", 7), 7);
}

TEST(Config, CommandLineOverridesWin) {
  const char* argv[] = {"prog", "--set", "a.b=2", "--c=true", "--name", "planes", "pos"};
  Config c = Config::from_args(7, const_cast<char**>(argv));
  EXPECT_EQ(c.get_int("a.b", 0), 2);
  EXPECT_TRUE(c.get_bool("c", false));
  EXPECT_EQ(c.get_string("name", ""), "planes");
  ASSERT_EQ(c.positional().size(), 1u);
}

TEST(Config, WrongTypeIsAClearError) {
  Config c = Config::from_toml_text("n = \"five\"\n");
  EXPECT_THROW(c.get_int("n", 0), ConfigError);
  EXPECT_THROW(Config::from_toml_text("this is = = not toml"), ConfigError);
}
