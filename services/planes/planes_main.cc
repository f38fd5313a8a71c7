// tiltmap-planes: MLS_SNAPSHOT in, PLANES out (docs/design.md §6).  LCM receive in the main thread, plane
// extraction in a worker; when snapshots come faster than they are processed the newest waiting
// one wins and the ones it replaced are counted as skipped.
//
//   tiltmap-planes --config services/planes/planes.toml
//   tiltmap-planes --config services/planes/planes.toml --offline FILE --out planes.json
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <mutex>
#include <optional>
#include <thread>
#include <tiltmap_lcm/mls_snapshot_t.hpp>
#include <tiltmap_lcm/plane_list_t.hpp>
#include <tiltmap_lcm/pose2d_t.hpp>

#include "planes_io.h"
#include "tiltmap/service.h"
#include "tiltmap/snapshot.h"

namespace tp = tiltmap::planes;

namespace {

using Clock = std::chrono::steady_clock;

// What the worker hands back to the main thread: a message to publish and counters to add.
struct Outcome {
  std::optional<tiltmap_lcm::plane_list_t> message;
  std::vector<std::pair<std::string, std::string>> rejects;  // counter, reason
  int64_t bad_blocks = 0;
};

class PlaneWorker {
 public:
  PlaneWorker(tp::PlaneOptions options, bool report_timing)
      : options_(options), report_timing_(report_timing), thread_([this] { loop(); }) {}
  ~PlaneWorker() {
    {
      std::lock_guard<std::mutex> lock(mutex_);
      stop_ = true;
    }
    wake_.notify_all();
    thread_.join();
  }

  // Main thread: where the robot is (ROBOT_POSE), for the fan test, unless the config fixed it.
  void set_sensor_xy(double x, double y) {
    std::lock_guard<std::mutex> lock(mutex_);
    options_.sensor_x_m = x;
    options_.sensor_y_m = y;
  }

  // Main thread: a new snapshot; one still waiting is replaced (and counted as skipped).
  void submit(tiltmap_lcm::mls_snapshot_t snapshot) {
    {
      std::lock_guard<std::mutex> lock(mutex_);
      if (pending_) ++skipped_total_;
      pending_ = std::move(snapshot);
    }
    wake_.notify_all();
  }

  // Main thread: what finished since the last call.
  std::vector<Outcome> take() {
    std::lock_guard<std::mutex> lock(mutex_);
    std::vector<Outcome> out;
    out.swap(done_);
    return out;
  }
  int64_t skipped() {
    std::lock_guard<std::mutex> lock(mutex_);
    return skipped_total_;
  }
  bool busy() {
    std::lock_guard<std::mutex> lock(mutex_);
    return working_ || pending_.has_value();
  }

 private:
  void loop() {
    for (;;) {
      tiltmap_lcm::mls_snapshot_t snap;
      int64_t skipped_now;
      {
        std::unique_lock<std::mutex> lock(mutex_);
        wake_.wait(lock, [&] { return stop_ || pending_.has_value(); });
        if (stop_) return;
        snap = std::move(*pending_);
        pending_.reset();
        options_now_ = options_;
        working_ = true;
        skipped_now = skipped_total_;
      }
      Outcome o = process(snap, skipped_now);
      std::lock_guard<std::mutex> lock(mutex_);
      done_.push_back(std::move(o));
      working_ = false;
    }
  }

  Outcome process(const tiltmap_lcm::mls_snapshot_t& snap, int64_t skipped) {
    Outcome o;
    auto t0 = Clock::now();
    tiltmap_lcm::mls_block_list_t body;
    try {
      body = tiltmap::decode_snapshot(snap);
    } catch (const std::exception& e) {
      o.rejects.emplace_back("rejected_snapshot",
                             std::string("snapshot seq ") + std::to_string(snap.seq) + ": " + e.what());
      return o;
    }
    std::vector<tp::Block> blocks;
    try {
      blocks = tp::blocks_from_list(body, &o.bad_blocks);
    } catch (const std::exception& e) {
      o.rejects.emplace_back("rejected_snapshot",
                             std::string("snapshot seq ") + std::to_string(snap.seq) + ": " + e.what());
      return o;
    }
    if (o.bad_blocks > 0)
      o.rejects.emplace_back("rejected_blocks_nan", "snapshot seq " + std::to_string(snap.seq) + ": " +
                                                        std::to_string(o.bad_blocks) +
                                                        " blocks with NaN/absurd values ignored");
    tp::PlaneOptions opt = options_now_;
    opt.cell_size_m = body.cell_size_m;  // the map's own grid
    tp::PlaneResult r = tp::detect_planes(blocks, opt);
    tiltmap_lcm::plane_list_t m = tp::to_plane_list(r, body.nblocks);
    m.utime = snap.utime;  // from the message, never the wall clock (docs/design.md §2)
    m.snapshot_seq = snap.seq;
    m.snapshot_utime = snap.utime;
    m.skipped_snapshots = int32_t(skipped);
    m.compute_ms = report_timing_ ? float(std::chrono::duration<double, std::milli>(Clock::now() - t0).count()) : 0.f;
    o.message = std::move(m);
    return o;
  }

  tp::PlaneOptions options_, options_now_;
  bool report_timing_;
  std::mutex mutex_;
  std::condition_variable wake_;
  std::optional<tiltmap_lcm::mls_snapshot_t> pending_;
  std::vector<Outcome> done_;
  int64_t skipped_total_ = 0;
  bool working_ = false, stop_ = false;
  std::thread thread_;  // last: starts after the members it uses
};

class SnapshotHandler {
 public:
  explicit SnapshotHandler(PlaneWorker& worker, tiltmap::Service& svc) : worker_(worker), svc_(svc) {}
  void on_snapshot(const lcm::ReceiveBuffer*, const std::string&, tiltmap_lcm::mls_snapshot_t* s) {
    svc_.heartbeat().count("snapshots_in");
    worker_.submit(std::move(*s));
  }
  void on_pose(const lcm::ReceiveBuffer*, const std::string&, const tiltmap_lcm::pose2d_t* p) {
    if (!std::isfinite(p->x) || !std::isfinite(p->y)) {
      svc_.reject("rejected_pose", "ROBOT_POSE with a non-finite position");
      return;
    }
    worker_.set_sensor_xy(p->x, p->y);
    tiltmap::log_once("pose_in",
                      "sensor position from ROBOT_POSE: " + std::to_string(p->x) + ", " + std::to_string(p->y));
  }

 private:
  PlaneWorker& worker_;
  tiltmap::Service& svc_;
};

int run_offline(const tiltmap::Config& config, const tp::PlaneOptions& options) {
  const std::string in = config.get_string("offline", "");
  const std::string out = config.get_string("out", "planes.json");
  tp::MapInput input;
  try {
    input = tp::read_map_file(in, config.get_string("planes.snapshot_channel", "MLS_SNAPSHOT"),
                              int(config.get_int("snapshot_index", -1)));
  } catch (const std::exception& e) {
    std::cerr << "tiltmap-planes: " << e.what() << "\n";
    return 2;
  }
  int64_t bad = 0;
  std::vector<tp::Block> blocks = tp::blocks_from_list(input.body, &bad);
  tp::PlaneOptions opt = options;
  if (input.body.cell_size_m > 0) opt.cell_size_m = input.body.cell_size_m;
  tp::PlaneResult r = tp::detect_planes(blocks, opt);
  tiltmap_lcm::plane_list_t m = tp::to_plane_list(r, input.body.nblocks);
  m.utime = input.snapshot_utime;
  m.snapshot_seq = input.snapshot_seq;
  m.snapshot_utime = input.snapshot_utime;
  m.compute_ms = float(r.normals_ms + r.ransac_ms);
  std::ofstream f(out);
  f << tp::planes_json(m);
  if (!f) {
    std::cerr << "tiltmap-planes: cannot write " << out << "\n";
    return 2;
  }
  std::string lcm_out = config.get_string("out_lcm", "");
  if (!lcm_out.empty()) {
    std::vector<uint8_t> buf(size_t(m.getEncodedSize()));
    m.encode(buf.data(), 0, int(buf.size()));
    std::ofstream(lcm_out, std::ios::binary).write(reinterpret_cast<const char*>(buf.data()), long(buf.size()));
  }
  std::fprintf(stderr,
               "tiltmap-planes: %s (%s): %d blocks (%lld unusable), %d planes, %d left over, %lld candidates, %.1f ms "
               "(normals %.1f)\n",
               in.c_str(), input.source.c_str(), input.body.nblocks, static_cast<long long>(bad), m.nplanes,
               m.nleftover, static_cast<long long>(m.candidates), r.normals_ms + r.ransac_ms, r.normals_ms);
  for (const auto& p : m.planes)
    std::fprintf(stderr, "  plane %d %-7s n=(%+.3f %+.3f %+.3f) d=%+.3f m  %d blocks  rms %.1f mm\n", p.id,
                 tp::label_name(tp::Label(p.label)), p.normal[0], p.normal[1], p.normal[2],
                 p.normal[0] * p.point[0] + p.normal[1] * p.point[1] + p.normal[2] * p.point[2], p.ninliers,
                 p.rms_m * 1000);
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  try {
    tiltmap::Config config = tiltmap::Config::from_args(argc, argv);
    config.add_usage(config.program() +
                     " [--config FILE] [--set KEY=VALUE]... --offline FILE [--out planes.json] "
                     "[--out_lcm FILE] [--snapshot_index N]   (offline: the planes of one saved map; takes the "
                     "service's file, with no unknown-key check)");
    tp::PlaneOptions options = tp::options_from_config(config);
    // Offline is a tool that takes the service's file whole and uses the plane keys of it, so it does
    // not check for unknown keys; the service does (Service::run).
    if (config.has("offline") && !config.help_requested()) return run_offline(config, options);

    tiltmap::Service svc("planes", config);
    const std::string out_channel = config.get_string("planes.planes_channel", "PLANES");
    PlaneWorker worker(options, config.get_bool("planes.report_timing", true));
    SnapshotHandler handler(worker, svc);
    svc.subscribe_checked(config.get_string("planes.snapshot_channel", "MLS_SNAPSHOT"), &SnapshotHandler::on_snapshot,
                          &handler);
    // Without robot_pos_x/y in the config, the sensor is where ROBOT_POSE says (the fan test).  The
    // channel's key is read either way: reading a key is what declares it (tiltmap/config.h).
    const std::string pose_channel = config.get_string("planes.pose_channel", "ROBOT_POSE");
    if (!config.has("planes.robot_pos_x")) svc.subscribe_checked(pose_channel, &SnapshotHandler::on_pose, &handler);
    for (const char* c : {"snapshots_in", "snapshots_processed", "snapshots_skipped", "rejected_decode",
                          "rejected_snapshot", "rejected_blocks_nan", "planes_out"})
      svc.heartbeat().count(c, 0);
    int64_t skipped_seen = 0;
    return svc.run(
        [&](int64_t) {
          for (Outcome& o : worker.take()) {
            for (auto& [counter, why] : o.rejects) svc.reject(counter, why);
            if (o.bad_blocks > 1) svc.heartbeat().count("rejected_blocks_nan", o.bad_blocks - 1);
            if (o.message) {
              svc.lcm().publish(out_channel, &*o.message);
              svc.heartbeat().count("snapshots_processed");
              svc.heartbeat().count("planes_out", o.message->nplanes);
            }
          }
          int64_t skipped = worker.skipped();
          if (skipped > skipped_seen) {
            svc.heartbeat().count("snapshots_skipped", skipped - skipped_seen);
            skipped_seen = skipped;
          }
        },
        10);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "tiltmap-planes: %s\n", e.what());
    return 2;
  }
}
