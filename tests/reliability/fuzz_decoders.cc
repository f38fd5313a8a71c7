// tiltmap-fuzz-decoders: a bounded random-input driver (built with ASan + UBSan) for every decoder
// a hostile LCM publisher reaches inside a C++ service: the generated decode() of every
// tiltmap_lcm type, tiltmap::decode_snapshot (zlib + mls_block_list_t + its checks) and
// tiltmap::zlib_decompress.
//
//   tiltmap-fuzz-decoders [--seconds S] [--seed N] [--log-dir D]   (sanitizer logs: D/fuzz-<target>.log)
//
// Inputs are mutations of valid encodings: bit flips, 32-bit words overwritten with lying values
// (negative counts, INT32_MAX, NaN/Inf bit patterns), truncations, random tails, and raw random
// bytes behind the right type hash.  For each target it prints `name: value unit` lines:
//   fuzz.<target>.inputs, .rejected (decode said no), .threw (an exception escaped decode()),
// and for the first input that threw, its hex and the exception.  An exception escaping decode()
// is a crash in any service that decodes that type without a try/catch (LCM's typed subscribe
// has none).  The sanitizers abort the process on memory errors or undefined behaviour.
// Exit code: 0 when no exception escaped, 1 otherwise (the report reads the lines either way).
#include <fcntl.h>
#include <sys/mman.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <exception>
#include <functional>
#include <limits>
#include <random>
#include <string>
#include <tiltmap_lcm/error_t.hpp>
#include <tiltmap_lcm/heartbeat_t.hpp>
#include <tiltmap_lcm/laser_scan_t.hpp>
#include <tiltmap_lcm/mls_block_list_t.hpp>
#include <tiltmap_lcm/mls_request_t.hpp>
#include <tiltmap_lcm/mls_section_t.hpp>
#include <tiltmap_lcm/mls_snapshot_t.hpp>
#include <tiltmap_lcm/nav_grid_t.hpp>
#include <tiltmap_lcm/nav_path_t.hpp>
#include <tiltmap_lcm/plane_list_t.hpp>
#include <tiltmap_lcm/plane_t.hpp>
#include <tiltmap_lcm/point_cloud_t.hpp>
#include <tiltmap_lcm/pose2d_t.hpp>
#include <tiltmap_lcm/projection_params_t.hpp>
#include <tiltmap_lcm/ptu_command_t.hpp>
#include <tiltmap_lcm/ptu_motion_t.hpp>
#include <tiltmap_lcm/ptu_state_t.hpp>
#include <tiltmap_lcm/sim_scan_truth_t.hpp>
#include <tiltmap_lcm/sweep_request_t.hpp>
#include <tiltmap_lcm/sweep_status_t.hpp>
#include <vector>

#include "tiltmap/snapshot.h"
#include "tiltmap/zlib_codec.h"

namespace {

using Bytes = std::vector<uint8_t>;
using Clock = std::chrono::steady_clock;

struct Stats {
  std::string name;
  long inputs = 0, rejected = 0, threw = 0;
  std::string first_throw;  // "hex -> what"
};

std::string hex(const Bytes& b, size_t limit = 96) {
  static const char* d = "0123456789abcdef";
  std::string s;
  for (size_t k = 0; k < b.size() && k < limit; ++k) {
    s += d[b[k] >> 4];
    s += d[b[k] & 15];
  }
  if (b.size() > limit) s += "...(" + std::to_string(b.size()) + " bytes)";
  return s;
}

const uint32_t kLies[] = {0x00000000u,         0x00000001u,         0x00000002u,          0x00000010u, 0x000002AAu,
                          0x7FFFFFFFu,         0x80000000u,         0xFFFFFFFFu,          0xFFFFFFFEu, 0x00010000u,
                          0x7FC00000u /*NaN*/, 0x7F800000u /*Inf*/, 0xFF800000u /*-Inf*/, 0x00100000u, 0x04000000u};

// One mutation of `seed` (a valid encoding whose first 8 bytes are the type hash).
Bytes mutate(const Bytes& seed, std::mt19937_64& rng) {
  Bytes b = seed;
  auto pick = [&](size_t n) { return n ? static_cast<size_t>(rng() % n) : 0; };
  int rounds = 1 + static_cast<int>(rng() % 4);
  for (int r = 0; r < rounds; ++r) {
    switch (rng() % 8) {
      case 0:  // bit flips past the hash
        if (b.size() > 8) b[8 + pick(b.size() - 8)] ^= static_cast<uint8_t>(1u << (rng() % 8));
        break;
      case 1:
      case 2: {  // a 32-bit big-endian word overwritten with a lie (counts, floats)
        if (b.size() < 12) break;
        size_t at = 8 + pick(b.size() - 11);
        uint32_t v = kLies[pick(sizeof(kLies) / sizeof(kLies[0]))];
        for (int k = 0; k < 4; ++k) b[at + k] = static_cast<uint8_t>(v >> (24 - 8 * k));
        break;
      }
      case 3:  // truncated
        if (b.size() > 8) b.resize(8 + pick(b.size() - 8));
        break;
      case 4: {  // a random tail (so a grown count finds bytes to decode)
        size_t n = 1 + pick(rng() % 4 == 0 ? 4096 : 64);
        for (size_t k = 0; k < n; ++k) b.push_back(static_cast<uint8_t>(rng()));
        break;
      }
      case 5: {  // random bytes behind the hash
        size_t n = pick(256);
        b.resize(8);
        for (size_t k = 0; k < n; ++k) b.push_back(static_cast<uint8_t>(rng()));
        break;
      }
      case 6:  // a double's exponent made NaN/Inf
        if (b.size() >= 16) {
          size_t at = 8 + pick(b.size() - 15);
          b[at] = 0x7F;
          b[at + 1] = 0xF0 | static_cast<uint8_t>(rng() % 16);
        }
        break;
      default:  // totally random, hash included
        if (rng() % 4 == 0) {
          b.assign(pick(64), 0);
          for (auto& c : b) c = static_cast<uint8_t>(rng());
        }
        break;
    }
  }
  return b;
}

// The input being decoded, in memory shared with the parent (fork mode, see main).
size_t* g_current = nullptr;
uint8_t* g_current_bytes = nullptr;
void note(const Bytes& in) {
  if (!g_current) return;
  size_t n = std::min<size_t>(in.size(), 1 << 16);
  std::memcpy(g_current_bytes, in.data(), n);
  *g_current = n;
}

std::string last_line_with(const std::string& path, const char* a, const char* b) {
  FILE* f = std::fopen(path.c_str(), "r");
  if (!f) return "";
  char line[4096];
  std::string found;
  while (std::fgets(line, sizeof line, f)) {
    if (std::strstr(line, a) || (*b && std::strstr(line, b))) {
      found = line;
      while (!found.empty() && (found.back() == '\n' || found.back() == '\r')) found.pop_back();
    }
  }
  std::fclose(f);
  return found;
}

long count_lines_with(const std::string& path, const char* a) {
  FILE* f = std::fopen(path.c_str(), "r");
  if (!f) return 0;
  char line[4096];
  long n = 0;
  while (std::fgets(line, sizeof line, f)) n += std::strstr(line, a) != nullptr;
  std::fclose(f);
  return n;
}

void record_throw(Stats& st, const Bytes& in, const std::string& what) {
  ++st.threw;
  if (st.first_throw.empty()) st.first_throw = hex(in) + " -> " + what;
}

template <class T>
Bytes encoding_of(const T& m) {
  Bytes b(static_cast<size_t>(m.getEncodedSize()));
  m.encode(b.data(), 0, static_cast<int>(b.size()));
  return b;
}

// decode() of T on the input: a bool "decoded", or an exception recorded.
template <class T>
void decode_one(Stats& st, const Bytes& in) {
  note(in);
  ++st.inputs;
  try {
    T m;
    if (m.decode(in.data(), 0, static_cast<int>(in.size())) < 0) ++st.rejected;
  } catch (const std::exception& e) {
    record_throw(st, in, std::string(T::getTypeName()) + "::decode threw " + e.what());
  }
}

template <class T>
std::function<void(std::mt19937_64&)> lcm_target(Stats& st, std::vector<Bytes> seeds) {
  seeds.push_back(encoding_of(T()));
  return [&st, seeds](std::mt19937_64& rng) {
    const Bytes& seed = seeds[rng() % seeds.size()];
    decode_one<T>(st, rng() % 16 == 0 ? seed : mutate(seed, rng));
  };
}

// Seeds with arrays in them, so mutations land on real counts and elements.
Bytes seed_scan() {
  tiltmap_lcm::laser_scan_t m{};
  m.nranges = 682;
  m.ranges_mm.assign(682, 1234);
  m.cluster = 1;
  m.first_step = 44;
  m.last_step = 725;
  return encoding_of(m);
}
Bytes seed_points() {
  tiltmap_lcm::point_cloud_t m{};
  m.npoints = 5;
  m.xyz.assign(5, std::vector<float>{1.f, 2.f, 0.5f});
  m.variance.assign(5, 1e-4f);
  m.dt_s.assign(5, 0.01f);
  m.origin_index.assign(5, 0);
  m.norigins = 1;
  m.origins.assign(1, std::vector<float>{0.f, 0.f, 0.4f});
  m.source = "sync";
  return encoding_of(m);
}
tiltmap_lcm::mls_block_list_t body_with_blocks(int n) {
  tiltmap_lcm::mls_block_list_t b{};
  b.cell_size_m = 0.05;
  b.ni = b.nj = 4;
  b.nblocks = n;
  for (int k = 0; k < n; ++k) {
    b.cell_i.push_back(k % 4);
    b.cell_j.push_back(k / 4);
    b.x.push_back(0.1f * k);
    b.y.push_back(0.1f);
    b.z.push_back(0.0f);
    b.variance.push_back(1e-4f);
    b.height.push_back(k % 2 ? 0.5f : 0.f);
    b.hits.push_back(3);
    b.kind.push_back(static_cast<int8_t>(k % 2));
    b.flags.push_back(0);
  }
  b.ncells = 16;
  b.observed_z_min.assign(16, 0.f);
  b.observed_z_max.assign(16, 1.f);
  return b;
}
Bytes seed_snapshot(bool compress) {
  tiltmap_lcm::mls_snapshot_t s{};
  tiltmap::encode_snapshot(body_with_blocks(6), s, compress);
  return encoding_of(s);
}
Bytes seed_plane_list() {
  tiltmap_lcm::plane_list_t m{};
  m.nplanes = 2;
  for (int k = 0; k < 2; ++k) {
    tiltmap_lcm::plane_t p{};
    p.ninliers = 3;
    p.inlier_block = {0, 1, 2};
    p.normal[2] = 1.0;
    m.planes.push_back(p);
  }
  return encoding_of(m);
}
Bytes seed_nav_grid() {
  tiltmap_lcm::nav_grid_t m{};
  m.width = m.height = 4;
  m.n_mrpt_bytes = 8;
  m.mrpt_gridmap.assign(8, 7);
  m.n_class_bytes = 16;
  m.classes.assign(16, 1);
  return encoding_of(m);
}
Bytes seed_heartbeat() {
  tiltmap_lcm::heartbeat_t m{};
  m.name = "mls_map";
  m.state = "ready";
  m.ncounters = 2;
  m.counter_names = {"points_in", "rejected_nan"};
  m.counter_values = {10, 1};
  return encoding_of(m);
}
Bytes seed_sweep() {
  tiltmap_lcm::sweep_request_t m{};
  m.npans = 2;
  m.pans_rad = {0.0, 0.5};
  m.tilt_init_rad = -0.78;
  m.tilt_end_rad = 0.26;
  m.tilt_inc_rad = 0.0087;
  return encoding_of(m);
}
Bytes seed_path() {
  tiltmap_lcm::nav_path_t m{};
  m.npoints = 3;
  m.x = {0, 1, 2};
  m.y = {0, 0, 1};
  return encoding_of(m);
}

// decode_snapshot on the envelope, plus a handcrafted lying body behind a valid envelope.
std::function<void(std::mt19937_64&)> snapshot_target(Stats& st) {
  std::vector<Bytes> seeds = {seed_snapshot(true), seed_snapshot(false)};
  Bytes body = encoding_of(body_with_blocks(6));
  return [&st, seeds, body](std::mt19937_64& rng) {
    Bytes in;
    if (rng() % 2) {
      in = mutate(seeds[rng() % 2], rng);
    } else {  // a valid envelope around a mutated (lying) body, compressed or raw
      Bytes lie = mutate(body, rng);
      tiltmap_lcm::mls_snapshot_t s{};
      s.encoding = static_cast<int8_t>(rng() % 2);
      s.payload = s.encoding ? tiltmap::zlib_compress(lie.data(), lie.size()) : lie;
      s.nbytes = static_cast<int32_t>(s.payload.size());
      s.raw_bytes = static_cast<int32_t>(lie.size());
      in = encoding_of(s);
    }
    note(in);
    ++st.inputs;
    try {
      tiltmap_lcm::mls_snapshot_t s;
      if (s.decode(in.data(), 0, static_cast<int>(in.size())) < 0) {
        ++st.rejected;
        return;
      }
      tiltmap::decode_snapshot(s);
    } catch (const tiltmap::SnapshotError&) {
      ++st.rejected;  // the documented refusal
    } catch (const std::exception& e) {
      record_throw(st, in, std::string("decode_snapshot threw a non-SnapshotError: ") + e.what());
    }
  };
}

std::function<void(std::mt19937_64&)> zlib_target(Stats& st) {
  Bytes plain(3000);
  for (size_t k = 0; k < plain.size(); ++k) plain[k] = static_cast<uint8_t>(k * 7 % 13);
  Bytes packed = tiltmap::zlib_compress(plain.data(), plain.size());
  packed.insert(packed.begin(), 8, 0);  // mutate() keeps the first 8 bytes: pad, stripped below
  return [&st, packed](std::mt19937_64& rng) {
    Bytes in = mutate(packed, rng);
    in.erase(in.begin(), in.begin() + std::min<size_t>(8, in.size()));
    note(in);
    ++st.inputs;
    try {
      tiltmap::zlib_decompress(in.data(), in.size(), 1u << 20);
    } catch (const std::runtime_error&) {
      ++st.rejected;  // documented
    } catch (const std::exception& e) {
      record_throw(st, in, std::string("zlib_decompress threw ") + e.what());
    }
  };
}

}  // namespace

int main(int argc, char** argv) {
  double seconds = 10.0;
  uint64_t seed = 1;
  std::string log_dir = "/tmp";
  for (int k = 1; k < argc; ++k) {
    std::string a = argv[k];
    if (a == "--seconds" && k + 1 < argc)
      seconds = std::atof(argv[++k]);
    else if (a == "--seed" && k + 1 < argc)
      seed = std::strtoull(argv[++k], nullptr, 10);
    else if (a == "--log-dir" && k + 1 < argc)
      log_dir = argv[++k];
    else {
      std::fprintf(stderr, "usage: tiltmap-fuzz-decoders [--seconds S] [--seed N] [--log-dir D]\n");
      return 2;
    }
  }
  using namespace tiltmap_lcm;
  std::vector<Stats> stats(22);
  std::vector<std::function<void(std::mt19937_64&)>> targets;
  int i = 0;
  auto add = [&](const char* name, std::function<void(std::mt19937_64&)> f) {
    stats[i].name = name;
    targets.push_back(std::move(f));
    ++i;
  };
  // Stats must not move after a target captured it: reserved above (22 entries).
  add("error_t", lcm_target<tiltmap_lcm::error_t>(stats[i], {}));
  add("heartbeat_t", lcm_target<heartbeat_t>(stats[i], {seed_heartbeat()}));
  add("laser_scan_t", lcm_target<laser_scan_t>(stats[i], {seed_scan()}));
  add("mls_block_list_t", lcm_target<mls_block_list_t>(stats[i], {encoding_of(body_with_blocks(6))}));
  add("mls_request_t", lcm_target<mls_request_t>(stats[i], {}));
  add("mls_section_t", lcm_target<mls_section_t>(stats[i], {}));
  add("mls_snapshot_t", lcm_target<mls_snapshot_t>(stats[i], {seed_snapshot(true)}));
  add("nav_grid_t", lcm_target<nav_grid_t>(stats[i], {seed_nav_grid()}));
  add("nav_path_t", lcm_target<nav_path_t>(stats[i], {seed_path()}));
  add("plane_list_t", lcm_target<plane_list_t>(stats[i], {seed_plane_list()}));
  add("plane_t", lcm_target<plane_t>(stats[i], {}));
  add("point_cloud_t", lcm_target<point_cloud_t>(stats[i], {seed_points()}));
  add("pose2d_t", lcm_target<pose2d_t>(stats[i], {}));
  add("projection_params_t", lcm_target<projection_params_t>(stats[i], {}));
  add("ptu_command_t", lcm_target<ptu_command_t>(stats[i], {}));
  add("ptu_motion_t", lcm_target<ptu_motion_t>(stats[i], {}));
  add("ptu_state_t", lcm_target<ptu_state_t>(stats[i], {}));
  add("sim_scan_truth_t", lcm_target<sim_scan_truth_t>(stats[i], {}));
  add("sweep_request_t", lcm_target<sweep_request_t>(stats[i], {seed_sweep()}));
  add("sweep_status_t", lcm_target<sweep_status_t>(stats[i], {}));
  add("decode_snapshot", snapshot_target(stats[i]));
  add("zlib_decompress", zlib_target(stats[i]));

  // Fork mode: each target runs in a child process that notes every input in shared memory before
  // decoding it; when the child dies (a sanitizer abort, an uncaught exception, a signal) the parent
  // records the crash with that input and forks a new child until the target's time is up.
  struct Shared {
    long inputs, rejected, threw;
    size_t cur_len;
    uint8_t cur[1 << 16];
  };
  auto* sh =
      static_cast<Shared*>(mmap(nullptr, sizeof(Shared), PROT_READ | PROT_WRITE, MAP_SHARED | MAP_ANONYMOUS, -1, 0));
  g_current = &sh->cur_len;
  g_current_bytes = sh->cur;
  const auto per_target = std::chrono::duration<double>(seconds / targets.size());
  long total = 0, threw = 0, crashes = 0, ub_reports = 0;
  for (size_t t = 0; t < targets.size(); ++t) {
    std::memset(sh, 0, sizeof(Shared));
    auto end = Clock::now() + per_target;
    long target_crashes = 0;
    std::string first_crash;
    std::string log = log_dir + "/fuzz-" + stats[t].name + ".log";
    std::remove(log.c_str());
    int restarts = 0;
    long base_inputs = 0, base_rejected = 0, base_threw = 0;
    while (Clock::now() < end && restarts < 50) {
      std::fflush(stdout);
      base_inputs = sh->inputs;
      base_rejected = sh->rejected;
      base_threw = sh->threw;
      pid_t pid = fork();
      if (pid == 0) {
        int fd = open(log.c_str(), O_WRONLY | O_CREAT | O_APPEND, 0644);
        if (fd >= 0) dup2(fd, 2);
        stats[t].inputs = stats[t].rejected = stats[t].threw = 0;
        std::mt19937_64 rng(seed * 1000003u + t * 7919u + static_cast<uint64_t>(restarts));
        while (Clock::now() < end) {
          for (int k = 0; k < 16; ++k) targets[t](rng);
          sh->inputs = base_inputs + stats[t].inputs;  // live, so a crash loses at most 16
          sh->rejected = base_rejected + stats[t].rejected;
          sh->threw = base_threw + stats[t].threw;
        }
        if (!stats[t].first_throw.empty()) {
          std::string s = stats[t].first_throw.substr(0, sizeof(sh->cur) - 1);
          std::memcpy(sh->cur, s.data(), s.size());
          sh->cur[s.size()] = 0;
          sh->cur_len = static_cast<size_t>(-1);  // marks: cur holds the first throw's text
        }
        _exit(0);
      }
      int status = 0;
      waitpid(pid, &status, 0);
      stats[t].inputs = sh->inputs;
      stats[t].rejected = sh->rejected;
      stats[t].threw = sh->threw;
      if (WIFEXITED(status) && WEXITSTATUS(status) == 0) {
        if (sh->cur_len == static_cast<size_t>(-1) && stats[t].first_throw.empty())
          stats[t].first_throw = reinterpret_cast<const char*>(sh->cur);
        break;
      }
      // crashed: the input it was on is in shared memory (inputs before it are lost from the tally,
      // count at least the crashing one)
      ++restarts;
      ++target_crashes;
      sh->inputs += 1;
      stats[t].inputs = sh->inputs;
      if (first_crash.empty()) {
        size_t n = std::min(sh->cur_len, sizeof(sh->cur));
        first_crash = hex(Bytes(sh->cur, sh->cur + n)) + " -> " +
                      (WIFSIGNALED(status) ? "signal " + std::to_string(WTERMSIG(status))
                                           : "exit " + std::to_string(WEXITSTATUS(status))) +
                      "; " + last_line_with(log, "SUMMARY:", "terminate called");
      }
    }
    const Stats& s = stats[t];
    long ub = count_lines_with(log, "runtime error:");
    std::printf("fuzz.%s.inputs: %ld count\n", s.name.c_str(), s.inputs);
    std::printf("fuzz.%s.rejected: %ld count\n", s.name.c_str(), s.rejected);
    std::printf("fuzz.%s.threw: %ld count\n", s.name.c_str(), s.threw);
    std::printf("fuzz.%s.crashes: %ld count\n", s.name.c_str(), target_crashes);
    std::printf("fuzz.%s.ub_reports: %ld count\n", s.name.c_str(), ub);
    if (!s.first_throw.empty()) std::printf("finding.%s.throw: %s\n", s.name.c_str(), s.first_throw.c_str());
    if (!first_crash.empty()) std::printf("finding.%s.crash: %s\n", s.name.c_str(), first_crash.c_str());
    if (ub) std::printf("finding.%s.ub: %s\n", s.name.c_str(), last_line_with(log, "runtime error:", "").c_str());
    std::fflush(stdout);
    total += s.inputs;
    threw += s.threw;
    crashes += target_crashes;
    ub_reports += ub;
  }
  std::printf("fuzz.decoders.inputs: %ld count\n", total);
  std::printf("fuzz.decoders.threw: %ld count\n", threw);
  std::printf("fuzz.decoders.crashes: %ld count\n", crashes);
  std::printf("fuzz.decoders.ub_reports: %ld count\n", ub_reports);
  threw += crashes + ub_reports;
  return threw ? 1 : 0;
}
