#include "planes_io.h"

#include <cmath>
#include <cstdio>
#include <fstream>
#include <iterator>
#include <lcm/lcm-cpp.hpp>
#include <sstream>
#include <tiltmap_lcm/mls_snapshot_t.hpp>

#include "checkpoint.h"
#include "tiltmap/snapshot.h"
#include "tiltmap/zlib_codec.h"

namespace tiltmap::planes {
namespace {
constexpr double kDeg = 3.14159265358979323846 / 180.0;

std::vector<uint8_t> read_all(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw InputError("cannot read " + path);
  return std::vector<uint8_t>(std::istreambuf_iterator<char>(in), {});
}

bool decode_body(const std::vector<uint8_t>& raw, tiltmap_lcm::mls_block_list_t& body) {
  if (raw.empty()) return false;
  return body.decode(raw.data(), 0, int(raw.size())) == int(raw.size());
}

// blocks.csv (docs/design.md §8): i,j,x,y,z,variance,height,hits,kind,plane; z is the top of a vertical block.
tiltmap_lcm::mls_block_list_t read_csv(const std::string& path, double cell_size_m) {
  std::ifstream in(path);
  if (!in) throw InputError("cannot read " + path);
  std::string line;
  std::getline(in, line);
  std::vector<std::string> header;
  {
    std::stringstream ss(line);
    std::string f;
    while (std::getline(ss, f, ',')) header.push_back(f);
  }
  auto col = [&](const char* name) {
    for (size_t k = 0; k < header.size(); ++k)
      if (header[k] == name) return int(k);
    throw InputError(path + ": no column '" + name + "'");
  };
  const int ci = col("i"), cj = col("j"), cx = col("x"), cy = col("y"), cz = col("z"), ch = col("height"),
            ck = col("kind");
  int cv = -1, chits = -1;
  for (size_t k = 0; k < header.size(); ++k) {
    if (header[k] == "variance") cv = int(k);
    if (header[k] == "hits") chits = int(k);
  }
  tiltmap_lcm::mls_block_list_t body{};
  body.cell_size_m = cell_size_m;
  int row = 1;
  while (std::getline(in, line)) {
    ++row;
    if (line.empty()) continue;
    std::vector<std::string> f;
    std::stringstream ss(line);
    std::string v;
    while (std::getline(ss, v, ',')) f.push_back(v);
    if (f.size() < header.size()) throw InputError(path + ": row " + std::to_string(row) + " is short");
    try {
      body.cell_i.push_back(std::stoi(f[ci]));
      body.cell_j.push_back(std::stoi(f[cj]));
      body.x.push_back(std::stof(f[cx]));
      body.y.push_back(std::stof(f[cy]));
      body.z.push_back(std::stof(f[cz]));
      body.height.push_back(std::stof(f[ch]));
      body.variance.push_back(cv >= 0 ? std::stof(f[cv]) : 0.f);
      body.hits.push_back(chits >= 0 ? std::stoi(f[chits]) : 1);
    } catch (const std::exception&) {
      throw InputError(path + ": row " + std::to_string(row) + " has a bad number");
    }
    bool vertical = f[ck] == "v" || f[ck] == "1";
    const int8_t kind = vertical ? int8_t(+tiltmap_lcm::mls_block_list_t::VERTICAL)
                                 : int8_t(+tiltmap_lcm::mls_block_list_t::HORIZONTAL);
    body.kind.push_back(kind);
    body.flags.push_back(0);
  }
  body.nblocks = int32_t(body.x.size());
  return body;
}

std::string num(double v) {
  if (!std::isfinite(v)) return "null";
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.6g", v);
  return buf;
}
std::string vec3(const double* v) { return "[" + num(v[0]) + ", " + num(v[1]) + ", " + num(v[2]) + "]"; }

}  // namespace

PlaneOptions options_from_config(const Config& c) {
  PlaneOptions o;
  o.max_angle_rad = c.get_double("planes.max_angle", 15.0) * kDeg;
  o.epsilon_m = c.get_double("planes.epsilon", 30.0) / 1000.0;
  o.probability = c.get_double("planes.probability", 0.99);
  o.radius_cells = int(c.get_int("planes.radius", 3));
  o.cell_size_m = c.get_double("planes.cell_size", 50.0) / 1000.0;
  o.min_inliers = int(c.get_int("planes.min_inliers", 50));
  o.batch = int(c.get_int("planes.batch", 8));
  o.max_candidates = c.get_int("planes.max_candidates", 50000);
  o.similar_normal_test = c.get_bool("planes.similar_normal_test", true);
  o.split_components = c.get_bool("planes.split_components", false);
  o.seed = uint64_t(c.get_int("planes.seed", 1));
  o.merge_distance_m = c.get_double("planes.merge_distance", 100.0) / 1000.0;
  // The sensor's position: robot_pos_x/y (mm, docs/design.md §7) when given, else unknown (no fan test).
  // Both keys are asked for (has() declares a key, tiltmap/config.h), so either one alone is known.
  const bool have_x = c.has("planes.robot_pos_x"), have_y = c.has("planes.robot_pos_y");
  if (have_x && have_y) {
    o.sensor_x_m = c.get_double("planes.robot_pos_x", 0.0) / 1000.0;
    o.sensor_y_m = c.get_double("planes.robot_pos_y", 0.0) / 1000.0;
  }
  o.fan_distance_m = c.get_double("planes.fan_distance", 160.0) / 1000.0;
  o.sensor_height_m = c.get_double("planes.robot_laser_height", 1000.0) / 1000.0;
  o.floor_max_abs_z_m = c.get_double("planes.floor_max_abs_z", 250.0) / 1000.0;
  o.label_angle_rad = c.get_double("planes.label_angle", 10.0) * kDeg;
  o.ceiling_min_area_m2 = c.get_double("planes.ceiling_min_area", 1.0);
  o.ramp_min_slope_rad = c.get_double("planes.ramp_min_slope", 3.0) * kDeg;
  o.ramp_max_slope_rad = c.get_double("planes.ramp_max_slope", 20.0) * kDeg;
  if (!(o.ramp_min_slope_rad > 0 && o.ramp_min_slope_rad < o.ramp_max_slope_rad &&
        o.ramp_max_slope_rad < 90 * kDeg - o.label_angle_rad))
    throw ConfigError("planes.ramp_min_slope and ramp_max_slope must satisfy 0 < min < max < 90 - label_angle (deg)");
  if (!(o.max_angle_rad > 0 && o.max_angle_rad < 90 * kDeg))
    throw ConfigError("planes.max_angle must be in (0, 90) deg");
  if (!(o.epsilon_m > 0)) throw ConfigError("planes.epsilon must be positive");
  if (!(o.probability > 0 && o.probability < 1)) throw ConfigError("planes.probability must be in (0, 1)");
  if (o.radius_cells < 1 || o.radius_cells > 50) throw ConfigError("planes.radius must be 1..50 cells");
  if (!(o.cell_size_m > 0)) throw ConfigError("planes.cell_size must be positive");
  if (o.min_inliers < 3 || o.batch < 1 || o.max_candidates < 1)
    throw ConfigError("planes: min_inliers >= 3, batch >= 1, max_candidates >= 1");
  return o;
}

std::vector<Block> blocks_from_list(const tiltmap_lcm::mls_block_list_t& body, int64_t* bad) {
  const size_t n = size_t(std::max(0, body.nblocks));
  if (body.cell_i.size() != n || body.cell_j.size() != n || body.x.size() != n || body.y.size() != n ||
      body.z.size() != n || body.height.size() != n || body.kind.size() != n)
    throw InputError("block arrays disagree with nblocks");
  std::vector<Block> blocks(n);
  int64_t nbad = 0;
  for (size_t k = 0; k < n; ++k) {
    Block& b = blocks[k];
    b.i = body.cell_i[k];
    b.j = body.cell_j[k];
    b.x = body.x[k];
    b.y = body.y[k];
    b.z = body.z[k];
    b.height = body.height[k];
    b.vertical = body.kind[k] == tiltmap_lcm::mls_block_list_t::VERTICAL || b.height > 0;
    if (!(std::isfinite(b.x) && std::isfinite(b.y) && std::isfinite(b.z) && std::isfinite(b.height) && b.height >= 0 &&
          std::fabs(b.x) < 1e5 && std::fabs(b.y) < 1e5 && std::fabs(b.z) < 1e5 && b.height < 1e5)) {
      b.x = b.y = b.z = NAN;  // never sampled, never an inlier
      b.height = 0;
      ++nbad;
    }
  }
  if (bad) *bad = nbad;
  return blocks;
}

MapInput read_map_file(const std::string& path, const std::string& channel, int index) {
  std::vector<uint8_t> raw = read_all(path);
  MapInput out;
  // An lcm-logger file starts with the event sync word 0xEDA1DA01.
  if (raw.size() >= 4 && raw[0] == 0xED && raw[1] == 0xA1 && raw[2] == 0xDA && raw[3] == 0x01) {
    lcm::LogFile log(path, "r");
    if (!log.good()) throw InputError("cannot open the lcm log " + path);
    std::vector<tiltmap_lcm::mls_snapshot_t> found;
    for (const lcm::LogEvent* e = log.readNextEvent(); e; e = log.readNextEvent()) {
      if (e->channel != channel) continue;
      tiltmap_lcm::mls_snapshot_t s;
      if (s.decode(e->data, 0, e->datalen) < 0) continue;
      found.push_back(std::move(s));
    }
    if (found.empty()) throw InputError(path + ": no " + channel + " in the log");
    int k = index < 0 ? int(found.size()) + index : index;
    if (k < 0 || k >= int(found.size())) throw InputError(path + ": no snapshot number " + std::to_string(index));
    try {
      out.body = decode_snapshot(found[size_t(k)]);
    } catch (const SnapshotError& e) {
      throw InputError(path + ": " + e.what());
    }
    out.snapshot_seq = found[size_t(k)].seq;
    out.snapshot_utime = found[size_t(k)].utime;
    out.source = "log";
    return out;
  }
  // An mls_map checkpoint, read by its one codec (services/mls_map/checkpoint.h: magic, version,
  // sizes and CRC checked).
  if (mls::looks_like_checkpoint(raw.data(), raw.size())) {
    try {
      mls::CheckpointMeta meta;
      out.body = mls::decode_checkpoint(raw.data(), raw.size(), meta);
      out.source = "checkpoint";
      return out;
    } catch (const std::exception& e) {
      throw InputError(path + ": checkpoint: " + e.what());
    }
  }
  if (raw.size() >= 6 && std::string(raw.begin(), raw.begin() + 6) == "i,j,x,") {
    out.body = read_csv(path, 0.05);
    out.source = "csv";
    return out;
  }
  tiltmap_lcm::mls_snapshot_t snap;
  if (snap.decode(raw.data(), 0, int(raw.size())) == int(raw.size())) {
    try {
      out.body = decode_snapshot(snap);
    } catch (const SnapshotError& e) {
      throw InputError(path + ": " + e.what());
    }
    out.snapshot_seq = snap.seq;
    out.snapshot_utime = snap.utime;
    out.source = "snapshot";
    return out;
  }
  if (decode_body(raw, out.body)) {
    out.source = "block_list";
    return out;
  }
  try {
    std::vector<uint8_t> inflated = zlib_decompress(raw.data(), raw.size(), kMaxSnapshotBodyBytes);
    if (decode_body(inflated, out.body)) {
      out.source = "block_list";
      return out;
    }
  } catch (const std::exception&) {
  }
  throw InputError(path + ": neither an lcm log, a snapshot, a block list nor a blocks.csv");
}

tiltmap_lcm::plane_list_t to_plane_list(const PlaneResult& r, int32_t nblocks) {
  tiltmap_lcm::plane_list_t m{};
  m.nblocks = nblocks;
  m.nleftover = int32_t(r.leftover.size());
  m.candidates = r.candidates;
  m.nplanes = int32_t(r.planes.size());
  for (const Plane& p : r.planes) {
    tiltmap_lcm::plane_t t{};
    t.id = p.id;
    for (int a = 0; a < 3; ++a) {
      t.point[a] = p.point[a];
      t.normal[a] = p.normal[a];
      t.axis_u[a] = p.axis_u[a];
      t.axis_v[a] = p.axis_v[a];
    }
    t.ninliers = int32_t(p.inliers.size());
    t.inlier_block = p.inliers;
    t.rms_m = float(p.rms_m);
    t.label = int8_t(p.label);
    t.min_u = p.min_u;
    t.max_u = p.max_u;
    t.min_v = p.min_v;
    t.max_v = p.max_v;
    m.planes.push_back(std::move(t));
  }
  return m;
}

std::string planes_json(const tiltmap_lcm::plane_list_t& m) {
  std::ostringstream o;
  o << "[";
  for (size_t k = 0; k < m.planes.size(); ++k) {
    const auto& p = m.planes[k];
    o << (k ? ",\n " : "\n ") << "{\"id\": " << p.id << ", \"point\": " << vec3(p.point)
      << ", \"normal\": " << vec3(p.normal) << ", \"inliers\": [";
    for (size_t q = 0; q < p.inlier_block.size(); ++q) o << (q ? ", " : "") << p.inlier_block[q];
    o << "], \"rms\": " << num(p.rms_m) << ", \"label\": \"" << label_name(Label(p.label))
      << "\", \"extent\": {\"axis_u\": " << vec3(p.axis_u) << ", \"axis_v\": " << vec3(p.axis_v)
      << ", \"min_u\": " << num(p.min_u) << ", \"max_u\": " << num(p.max_u) << ", \"min_v\": " << num(p.min_v)
      << ", \"max_v\": " << num(p.max_v) << ", \"corners\": [";
    const double us[4] = {p.min_u, p.max_u, p.max_u, p.min_u}, vs[4] = {p.min_v, p.min_v, p.max_v, p.max_v};
    for (int c = 0; c < 4; ++c) {
      double q[3];
      for (int a = 0; a < 3; ++a) q[a] = p.point[a] + us[c] * p.axis_u[a] + vs[c] * p.axis_v[a];
      o << (c ? ", " : "") << vec3(q);
    }
    o << "]}}";
  }
  o << (m.planes.empty() ? "]\n" : "\n]\n");
  return o.str();
}

}  // namespace tiltmap::planes
