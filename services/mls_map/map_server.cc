#include "map_server.h"

#include <cstdlib>
#include <filesystem>
#include <tiltmap_lcm/error_t.hpp>
#include <tiltmap_lcm/mls_section_t.hpp>

#include "block_list.h"
#include "tiltmap/log.h"
#include "tiltmap/snapshot.h"

namespace tiltmap::mls {
namespace {
// Longest a tick inserts before it lets the heartbeat and the periodic snapshot out (µs).
constexpr int64_t kInsertBudgetUs = 100000;
}  // namespace

Options options_from_config(const Config& c) {
  Options o;
  o.cell_size_m = c.get_double("cell_size", 50.0) / 1000.0;
  if (!(o.cell_size_m >= 0.005 && o.cell_size_m <= 10.0)) throw ConfigError("cell_size must be 5..10000 mm");
  o.length_of_grid = static_cast<int32_t>(c.get_int("length_of_grid", 400));
  o.width_of_grid = static_cast<int32_t>(c.get_int("width_of_grid", 400));
  if (o.length_of_grid <= 0 || o.width_of_grid <= 0 || o.length_of_grid > 1000000 || o.width_of_grid > 1000000)
    throw ConfigError("length_of_grid and width_of_grid must be 1..1e6 cells");
  const double rx = c.get_double("robot_pos_x", 2000.0) / 1000.0, ry = c.get_double("robot_pos_y", 3000.0) / 1000.0;
  // The initial extent is centred on the robot, on whole cells so that cell edges fall on
  // multiples of the cell size.
  o.origin_x_m = std::round((rx - 0.5 * o.length_of_grid * o.cell_size_m) / o.cell_size_m) * o.cell_size_m;
  o.origin_y_m = std::round((ry - 0.5 * o.width_of_grid * o.cell_size_m) / o.cell_size_m) * o.cell_size_m;
  if (c.has("grid_origin_x")) o.origin_x_m = c.get_double("grid_origin_x", 0.0) / 1000.0;
  if (c.has("grid_origin_y")) o.origin_y_m = c.get_double("grid_origin_y", 0.0) / 1000.0;
  o.growth_cells = static_cast<int32_t>(c.get_int("growth_cells", 2000));
  if (o.growth_cells < 0 || o.growth_cells > 1000000) throw ConfigError("growth_cells must be 0..1e6");
  o.max_abs_z_m = c.get_double("max_abs_z", 30000.0) / 1000.0;
  if (!(o.max_abs_z_m > 0 && o.max_abs_z_m <= 32.0)) throw ConfigError("max_abs_z must be in (0, 32000] mm");
  o.max_range_m = c.get_double("max_range", 30000.0) / 1000.0;
  o.max_tiles = c.get_int("max_tiles", 4096);
  o.carve_margin_sigmas = c.get_double("carve_margin_sigmas", 3.0);
  o.carve_margin_cells = c.get_double("carve_margin_cells", 0.5);
  o.vertical_carve_radius_cells = c.get_double("vertical_carve_radius_cells", 0.25);
  o.young_patch_hits = static_cast<uint32_t>(std::max<int64_t>(0, c.get_int("young_patch_hits", 3)));
  o.min_sigma_z_m = c.get_double("min_sigma_z", 2.0) / 1000.0;
  o.traversable_step_m = c.get_double("traversable_step", 100.0) / 1000.0;
  o.traversable_neighbours = static_cast<int32_t>(c.get_int("traversable_neighbours", 5));
  return o;
}

std::string default_checkpoint_dir() {
  const char* state = std::getenv("XDG_STATE_HOME");
  const char* home = std::getenv("HOME");
  std::filesystem::path base = state && *state ? std::filesystem::path(state)
                               : home && *home ? std::filesystem::path(home) / ".local" / "state"
                                               : std::filesystem::path("/tmp");
  return (base / "tiltmap" / "mls_map").string();
}

namespace {
void set_counter(Heartbeat& hb, const std::string& name, int64_t value) { hb.count(name, value - hb.counter(name)); }
}  // namespace

MapServer::MapServer(Service& svc, const Config& c) : svc_(svc), options_(options_from_config(c)), grid_(options_) {
  std::string dir = c.get_string("checkpoint_dir", "");
  if (dir.empty()) dir = default_checkpoint_dir();
  checkpoints_ = std::make_unique<CheckpointDir>(dir, static_cast<int>(c.get_int("checkpoint_keep", 2)));
  ch_points_ = c.get_string("points_channel", "POINTS");
  ch_status_ = c.get_string("sweep_status_channel", "SWEEP_STATUS");
  ch_request_ = c.get_string("request_channel", "MLS_REQUEST");
  ch_load_ = c.get_string("load_channel", "MLS_LOAD");
  ch_snapshot_ = c.get_string("snapshot_channel", "MLS_SNAPSHOT");
  ch_section_ = c.get_string("section_channel", "MLS_SECTION");
  ch_errors_ = c.get_string("errors_channel", "ERRORS");
  snapshot_period_s_ = c.get_double("snapshot_period_s", 1.0);
  checkpoint_period_s_ = c.get_double("checkpoint_period_s", 30.0);
  queue_max_ = static_cast<size_t>(std::max<int64_t>(1, c.get_int("queue_max_scans", 400)));
  svc_.subscribe_checked(ch_points_, &MapServer::on_points, this);
  svc_.subscribe_checked(ch_status_, &MapServer::on_status, this);
  svc_.subscribe_checked(ch_request_, &MapServer::on_request, this);
  svc_.subscribe_checked(ch_load_, &MapServer::on_load, this);
  log_info("grid " + std::to_string(options_.length_of_grid) + " x " + std::to_string(options_.width_of_grid) +
           " cells of " + std::to_string(options_.cell_size_m * 1000) + " mm from (" +
           std::to_string(options_.origin_x_m) + ", " + std::to_string(options_.origin_y_m) + "); checkpoints in " +
           checkpoints_->dir());
  for (const char* name : {"points_in",
                           "points_inserted",
                           "points_rejected_nonfinite",
                           "points_rejected_variance",
                           "points_rejected_bounds",
                           "points_rejected_range",
                           "points_rejected_origin",
                           "points_rejected_memory",
                           "rejected_decode",
                           "rejected_counts",
                           "scans_in",
                           "scans_seq_gaps",
                           "scans_dropped_overload",
                           "points_dropped_overload",
                           "snapshots_published",
                           "requests_refused",
                           "checkpoints_written",
                           "checkpoints_refused",
                           "loads",
                           "blocks",
                           "memory_bytes",
                           "queue_scans"})
    svc_.heartbeat().count(name, 0);
}

bool MapServer::restore() {
  tiltmap_lcm::mls_block_list_t body;
  CheckpointMeta meta;
  std::string path;
  std::vector<std::string> refused;
  bool ok = checkpoints_->restore_latest(body, meta, path, refused);
  for (const auto& r : refused) {
    log_error("checkpoint refused (kept on disk): " + r);
    svc_.heartbeat().count("checkpoints_refused");
  }
  if (!ok) {
    log_info("no valid checkpoint in " + checkpoints_->dir() + ": starting with an empty map");
    return false;
  }
  try {
    load_block_list(body, grid_);
  } catch (const std::exception& e) {
    log_error("checkpoint " + path + " does not fit this server's grid: " + e.what() + "; starting empty");
    svc_.heartbeat().count("checkpoints_refused");
    return false;
  }
  points_inserted_ = meta.points_inserted;
  last_sweep_id_ = meta.sweep_id;
  log_info("restored " + std::to_string(grid_.block_count()) + " blocks (" + std::to_string(points_inserted_) +
           " points) from " + path);
  update_gauges();
  return true;
}

// ------------------------------------------------------------------------------------ input
void MapServer::on_points(const lcm::ReceiveBuffer*, const std::string&, tiltmap_lcm::point_cloud_t* msg) {
  tiltmap_lcm::point_cloud_t& cloud = *msg;
  note_scan_seq(cloud.source, cloud.scan_seq);  // (before the checks: a message refused below did arrive)
  if (cloud.npoints < 0 || cloud.norigins < 0 || cloud.xyz.size() != static_cast<size_t>(cloud.npoints) ||
      cloud.variance.size() != cloud.xyz.size() || cloud.origin_index.size() != cloud.xyz.size() ||
      cloud.origins.size() != static_cast<size_t>(cloud.norigins)) {
    svc_.reject("rejected_counts", "POINTS message whose counts disagree with its arrays");
    return;
  }
  if (queue_.size() >= queue_max_) {
    svc_.heartbeat().count("scans_dropped_overload");
    svc_.heartbeat().count("points_dropped_overload", queue_.front().npoints);
    log_once("overload", "input queue full: dropping the oldest POINTS message");
    queue_.pop_front();
  }
  queue_.push_back(std::move(cloud));
}

// A gap in a source's scan_seq is a scan that never came: lost on the bus, or never sent (sync
// counts those it could not place).
void MapServer::note_scan_seq(const std::string& source, int64_t seq) {
  if (const int64_t lost = seq_gaps_.note(source, seq)) {
    svc_.heartbeat().count("scans_seq_gaps", lost);
    log_once("scans_seq_gaps", "POINTS from " + source + ": " + std::to_string(lost) + " scan(s) before scan_seq " +
                                   std::to_string(seq) + " never came (lost on the bus or not sent)");
  }
}

void MapServer::insert_cloud(const tiltmap_lcm::point_cloud_t& cloud) {
  auto& hb = svc_.heartbeat();
  hb.count("scans_in");
  for (int32_t k = 0; k < cloud.npoints; ++k) {
    const int32_t oi = cloud.origin_index[static_cast<size_t>(k)];
    if (oi < 0 || oi >= cloud.norigins) {
      svc_.reject("points_rejected_origin", "POINTS: origin_index out of range");
      continue;
    }
    Reject r = grid_.insert(cloud.origins[static_cast<size_t>(oi)].data(), cloud.xyz[static_cast<size_t>(k)].data(),
                            cloud.variance[static_cast<size_t>(k)]);
    if (r != Reject::kNone)
      log_once(std::string("reject_") + reject_name(r), std::string("POINTS: point rejected (") + reject_name(r) + ")");
  }
  if (cloud.sweep_id >= 0) last_sweep_id_ = cloud.sweep_id;
  last_data_utime_ = cloud.utime;
  changed_since_snapshot_ = changed_since_checkpoint_ = true;
}

void MapServer::on_status(const lcm::ReceiveBuffer*, const std::string&, const tiltmap_lcm::sweep_status_t* msg) {
  const tiltmap_lcm::sweep_status_t& st = *msg;
  if (st.state == tiltmap_lcm::sweep_status_t::DONE) sweeps_done_.push_back(st.sweep_id);
}

void MapServer::drain_queue() {
  while (!queue_.empty()) {
    tiltmap_lcm::point_cloud_t cloud = std::move(queue_.front());
    queue_.pop_front();
    insert_cloud(cloud);
  }
}

// ------------------------------------------------------------------------------------ output
void MapServer::publish_snapshot(int64_t request_id, const CellRegion* region) {
  tiltmap_lcm::mls_snapshot_t snap;
  snap.utime = last_data_utime_;
  snap.seq = ++snapshot_seq_;
  snap.request_id = request_id;
  snap.sweep_id = last_sweep_id_;
  snap.points_inserted = points_inserted_ + grid_.stats().points_inserted;
  encode_snapshot(to_block_list(grid_, region), snap);
  svc_.lcm().publish(ch_snapshot_, &snap);
  svc_.heartbeat().count("snapshots_published");
}

void MapServer::refuse(int64_t request_id, const std::string& channel, int code, const std::string& reason) {
  tiltmap_lcm::error_t err;
  err.utime = wall_utime();
  err.request_id = request_id;
  err.source = svc_.name();
  err.channel = channel;
  err.code = code;
  err.reason = reason;
  svc_.lcm().publish(ch_errors_, &err);
  svc_.reject("requests_refused", channel + ": " + reason);
}

void MapServer::answer_section(const tiltmap_lcm::mls_request_t& req) {
  using R = tiltmap_lcm::mls_request_t;
  tiltmap_lcm::mls_section_t out;
  out.utime = last_data_utime_;
  out.request_id = req.request_id;
  out.kind = req.kind;
  out.section_z = req.section_z;
  out.x0 = req.x0;
  out.y0 = req.y0;
  out.x1 = req.x1;
  out.y1 = req.y1;
  tiltmap_lcm::mls_block_list_t body;
  if (req.kind == R::HORIZONTAL_SECTION) {
    if (!std::isfinite(req.section_z)) return refuse(req.request_id, ch_request_, 3, "section_z must be finite");
    body = horizontal_section(grid_, req.section_z, std::isfinite(req.section_tolerance) ? req.section_tolerance : 0.0);
  } else if (req.kind == R::VERTICAL_SECTION) {
    if (!(std::isfinite(req.x0) && std::isfinite(req.y0) && std::isfinite(req.x1) && std::isfinite(req.y1)))
      return refuse(req.request_id, ch_request_, 3, "the section's segment must be finite");
    body = vertical_section(grid_, req.x0, req.y0, req.x1, req.y1);
  } else {
    CellRegion r;
    bool ok =
        req.has_region ? world_region(grid_, req.min_x, req.min_y, req.max_x, req.max_y, r) : full_region(grid_, r);
    if (!ok) return refuse(req.request_id, ch_request_, 4, "the region holds no observed cell");
    body = observed_bands(grid_, r);
  }
  out.map.utime = last_data_utime_;
  out.map.seq = snapshot_seq_;
  out.map.request_id = req.request_id;
  out.map.sweep_id = last_sweep_id_;
  out.map.points_inserted = points_inserted_ + grid_.stats().points_inserted;
  encode_snapshot(body, out.map);
  svc_.lcm().publish(ch_section_, &out);
}

void MapServer::on_request(const lcm::ReceiveBuffer*, const std::string& channel,
                           const tiltmap_lcm::mls_request_t* msg) {
  using R = tiltmap_lcm::mls_request_t;
  const R& req = *msg;
  drain_queue();  // a request sees every point received before it
  switch (req.kind) {
    case R::SNAPSHOT: {
      if (!req.has_region) return publish_snapshot(req.request_id, nullptr);
      CellRegion r;
      if (!world_region(grid_, req.min_x, req.min_y, req.max_x, req.max_y, r))
        return refuse(req.request_id, channel, 4, "the region is empty, not finite, or outside the map");
      return publish_snapshot(req.request_id, &r);
    }
    case R::CHECKPOINT: {
      std::string why;
      if (!write_checkpoint(&why)) refuse(req.request_id, channel, 5, "checkpoint failed: " + why);
      return;
    }
    case R::CLEAR:
      points_inserted_ -= grid_.stats().points_inserted;  // keep the total: only the map is forgotten
      grid_.clear();
      points_inserted_ += grid_.stats().points_inserted;
      last_sweep_id_ = -1;
      changed_since_snapshot_ = changed_since_checkpoint_ = true;
      log_info("map cleared on request " + std::to_string(req.request_id) + " from " + req.sender);
      return publish_snapshot(req.request_id, nullptr);
    case R::HORIZONTAL_SECTION:
    case R::VERTICAL_SECTION:
    case R::UNEXPLORED:
      return answer_section(req);
    default:
      return refuse(req.request_id, channel, 2, "unknown request kind " + std::to_string(req.kind));
  }
}

void MapServer::on_load(const lcm::ReceiveBuffer*, const std::string& channel, const tiltmap_lcm::mls_snapshot_t* msg) {
  const tiltmap_lcm::mls_snapshot_t& snap = *msg;
  tiltmap_lcm::mls_block_list_t body;
  try {
    body = decode_snapshot(snap);
    drain_queue();
    load_block_list(body, grid_);
  } catch (const std::exception& e) {
    return refuse(snap.request_id, channel, 6, std::string("map not loaded: ") + e.what());
  }
  points_inserted_ = snap.points_inserted - grid_.stats().points_inserted;
  last_sweep_id_ = snap.sweep_id;
  changed_since_snapshot_ = changed_since_checkpoint_ = true;
  svc_.heartbeat().count("loads");
  log_info("map loaded: " + std::to_string(grid_.block_count()) + " blocks");
  publish_snapshot(snap.request_id, nullptr);
}

bool MapServer::write_checkpoint(std::string* error) {
  try {
    CheckpointMeta meta{points_inserted_ + grid_.stats().points_inserted, last_sweep_id_};
    std::string path = checkpoints_->write(to_block_list(grid_, nullptr), meta);
    svc_.heartbeat().count("checkpoints_written");
    changed_since_checkpoint_ = false;
    log_once("checkpoint_written", "checkpoint written: " + path);
    return true;
  } catch (const std::exception& e) {
    log_error(std::string("checkpoint failed: ") + e.what());
    if (error) *error = e.what();
    return false;
  }
}

void MapServer::update_gauges() {
  auto& hb = svc_.heartbeat();
  const Stats& s = grid_.stats();
  set_counter(hb, "points_in", s.points_in + hb.counter("points_rejected_origin"));
  set_counter(hb, "points_inserted", s.points_inserted);
  set_counter(hb, "points_rejected_nonfinite", s.rejected_nonfinite);
  set_counter(hb, "points_rejected_variance", s.rejected_variance);
  set_counter(hb, "points_rejected_bounds", s.rejected_bounds);
  set_counter(hb, "points_rejected_range", s.rejected_range);
  set_counter(hb, "points_rejected_memory", s.rejected_memory);
  set_counter(hb, "blocks", static_cast<int64_t>(grid_.block_count()));
  set_counter(hb, "memory_bytes", static_cast<int64_t>(grid_.memory_bytes()));
  set_counter(hb, "queue_scans", static_cast<int64_t>(queue_.size()));
}

void MapServer::tick(int64_t now) {
  // Keep the socket drained (the queue, not the kernel buffer, decides what is dropped), then
  // insert one scan at a time, for at most insert_budget: under overload the queue never
  // empties, and a tick that waited for it would stop the heartbeats, the periodic snapshots
  // and the drop counts from going out (the load test caught it on a loaded machine).
  svc_.drain_pending();
  const int64_t budget_end = wall_utime() + kInsertBudgetUs;
  while (!queue_.empty()) {
    tiltmap_lcm::point_cloud_t cloud = std::move(queue_.front());
    queue_.pop_front();
    insert_cloud(cloud);
    svc_.drain_pending();
    if (wall_utime() >= budget_end) break;
  }
  // End of a sweep: its points are all in (the queue is empty), publish.
  while (queue_.empty() && !sweeps_done_.empty()) {
    sweeps_done_.pop_front();
    publish_snapshot(0, nullptr);
    changed_since_snapshot_ = false;
    last_snapshot_wall_ = now;
  }
  if (snapshot_period_s_ > 0 && changed_since_snapshot_ && now - last_snapshot_wall_ >= snapshot_period_s_ * 1e6) {
    publish_snapshot(0, nullptr);
    changed_since_snapshot_ = false;
    last_snapshot_wall_ = now;
  }
  if (last_checkpoint_wall_ == 0) last_checkpoint_wall_ = now;
  if (checkpoint_period_s_ > 0 && changed_since_checkpoint_ &&
      now - last_checkpoint_wall_ >= checkpoint_period_s_ * 1e6) {
    write_checkpoint();
    last_checkpoint_wall_ = now;
  }
  update_gauges();
}

void MapServer::shutdown() {
  drain_queue();
  if (changed_since_checkpoint_) write_checkpoint();
  update_gauges();
}

}  // namespace tiltmap::mls
