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

TEST(Config, KeysReadAreKnownAndTheRestAreRefusedWithTheirOrigin) {
  Config c = Config::from_toml_text("[sync]\nalgoritm = 2\nmin_range = 20\n", "sync.toml");
  c.set("robot_pos_x", "2000");
  EXPECT_EQ(c.get_int("sync.algorithm", 3), 3);  // the typo is not the key
  EXPECT_DOUBLE_EQ(c.get_double("sync.min_range", 10), 20);
  ASSERT_EQ(c.unknown_keys(), (std::vector<std::string>{"robot_pos_x", "sync.algoritm"}));
  try {
    c.check_known();
    FAIL() << "an unknown key passed";
  } catch (const ConfigError& e) {
    const std::string what = e.what();
    EXPECT_NE(what.find("unknown key 'sync.algoritm' in sync.toml (did you mean 'sync.algorithm'?)"), std::string::npos)
        << what;
    EXPECT_NE(what.find("unknown key 'robot_pos_x' on the command line (--set robot_pos_x=2000)"), std::string::npos)
        << what;
  }
  // A copy shares the known set: a key read on one is known to the other.
  Config copy = c;
  copy.get_double("robot_pos_x", 0);
  c.declare("sync.algoritm", "(a test)");
  EXPECT_NO_THROW(c.check_known());
}

TEST(Config, HasDeclaresAndUsageListsDefaultsAndValuesInForce) {
  const char* argv[] = {"/x/tiltmap-demo", "--help", "--set", "b=7"};
  Config c = Config::from_args(4, const_cast<char**>(argv));
  EXPECT_TRUE(c.help_requested());
  EXPECT_EQ(c.program(), "tiltmap-demo");
  EXPECT_FALSE(c.has("maybe"));
  c.get_int("b", 5);
  c.get_string("name", "x");
  const std::string u = c.usage();
  EXPECT_NE(u.find("usage: tiltmap-demo"), std::string::npos) << u;
  EXPECT_NE(u.find("maybe = (unset)"), std::string::npos) << u;
  EXPECT_NE(u.find("b     = 5    (now 7 on the command line (--set b=7))"), std::string::npos) << u;
  EXPECT_NE(u.find("name  = \"x\""), std::string::npos) << u;
  EXPECT_TRUE(c.unknown_keys().empty());
  c.set("typo", "1");
  EXPECT_NE(c.usage().find("unknown keys (without --help, an error):\n  typo on the command line (--set typo=1)"),
            std::string::npos)
      << c.usage();
}

namespace {
void ask_version() {
  const char* argv[] = {"prog", "--version"};
  Config::from_args(2, const_cast<char**>(argv));
}
}  // namespace

TEST(Config, VersionComesFromTheBuild) {
  EXPECT_STRNE(tiltmap::project_version(), "unknown");
  EXPECT_EXIT(ask_version(), ::testing::ExitedWithCode(0), "");
}
