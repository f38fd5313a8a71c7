#include "checkpoint.h"

#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>

#include "block_list.h"
#include "test_room.h"

using namespace tiltmap::mls;
namespace fs = std::filesystem;

namespace {

tiltmap_lcm::mls_block_list_t room_list() {
  Options o;
  o.origin_x_m = o.origin_y_m = 0;
  MlsGrid g(o);
  for (const auto& b : test_room::room_beams(10, 60)) g.insert(b.origin, b.point, b.variance);
  return to_block_list(g, nullptr);
}

std::string temp_dir(const char* name) {
  fs::path p = fs::temp_directory_path() / (std::string("mls_ckpt_") + name + std::to_string(::getpid()));
  fs::remove_all(p);
  return p.string();
}

}  // namespace

TEST(Checkpoint, RoundTrip) {
  auto body = room_list();
  CheckpointMeta meta{12345, 7};
  auto bytes = encode_checkpoint(body, meta);
  CheckpointMeta back;
  auto decoded = decode_checkpoint(bytes.data(), bytes.size(), back);
  EXPECT_EQ(back.points_inserted, 12345);
  EXPECT_EQ(back.sweep_id, 7);
  EXPECT_EQ(decoded.nblocks, body.nblocks);
  EXPECT_EQ(decoded.z, body.z);
}

TEST(Checkpoint, TruncatedCorruptAndForeignFilesAreRefused) {
  auto bytes = encode_checkpoint(room_list(), CheckpointMeta{});
  CheckpointMeta meta;
  EXPECT_THROW(decode_checkpoint(bytes.data(), bytes.size() - 1, meta), CheckpointError);
  EXPECT_THROW(decode_checkpoint(bytes.data(), 20, meta), CheckpointError);
  auto flipped = bytes;
  flipped[flipped.size() / 2] ^= 0x40;
  try {
    decode_checkpoint(flipped.data(), flipped.size(), meta);
    FAIL() << "a flipped bit was not detected";
  } catch (const CheckpointError& e) {
    EXPECT_NE(std::string(e.what()).find("CRC"), std::string::npos);
  }
  auto foreign = bytes;
  foreign[0] = 'X';
  EXPECT_THROW(decode_checkpoint(foreign.data(), foreign.size(), meta), CheckpointError);
}

TEST(Checkpoint, DirectoryKeepsTwoAndFallsBackPastACorruptOne) {
  const std::string dir = temp_dir("dir");
  CheckpointDir ck(dir);
  auto body = room_list();
  ck.write(body, CheckpointMeta{1, 1});
  ck.write(body, CheckpointMeta{2, 2});
  std::string newest = ck.write(body, CheckpointMeta{3, 3});
  ASSERT_EQ(ck.list().size(), 2u);
  // Truncate the newest (a crash mid-copy, a full disk): the previous one is restored.
  fs::resize_file(newest, fs::file_size(newest) / 2);
  tiltmap_lcm::mls_block_list_t restored;
  CheckpointMeta meta;
  std::string path;
  std::vector<std::string> refused;
  ASSERT_TRUE(ck.restore_latest(restored, meta, path, refused));
  EXPECT_EQ(meta.points_inserted, 2);
  ASSERT_EQ(refused.size(), 1u);
  EXPECT_NE(refused[0].find("truncated"), std::string::npos);
  EXPECT_TRUE(fs::exists(newest)) << "a refused file is kept for inspection";
  EXPECT_FALSE(fs::exists(newest + ".tmp"));
  fs::remove_all(dir);
}
