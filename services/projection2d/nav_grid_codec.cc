#include "nav_grid_codec.h"

#include <mrpt/io/CMemoryStream.h>
#include <mrpt/serialization/CArchive.h>
#include <zlib.h>

#include <cmath>
#include <limits>
#include <string>

#include "tiltmap/zlib_codec.h"

namespace tiltmap::projection2d {

float occupancy_of(int8_t c) {
  switch (c) {
    case kFree:
      return 1.0f;
    case kObstacle:
    case kNegative:
      return 0.0f;
    default:
      return 0.5f;
  }
}

namespace {

// The class raster into an MRPT grid of the same geometry (already sized).
void fill_occupancy(const NavGrid& g, mrpt::maps::COccupancyGridMap2D& map) {
  if (static_cast<int>(map.getSizeX()) != g.width || static_cast<int>(map.getSizeY()) != g.height)
    throw NavGridError("MRPT resized the grid to " + std::to_string(map.getSizeX()) + "x" +
                       std::to_string(map.getSizeY()));
  // MRPT stores log-odds; three values only, so convert each once.
  using Cell = mrpt::maps::COccupancyGridMap2D::cellType;
  const Cell lf = mrpt::maps::COccupancyGridMap2D::p2l(1.0f), lo = mrpt::maps::COccupancyGridMap2D::p2l(0.0f),
             lu = mrpt::maps::COccupancyGridMap2D::p2l(0.5f);
  const Cell lut[4] = {lu, lf, lo, lo};
  for (int y = 0; y < g.height; ++y) {
    Cell* row = map.getRow(y);
    const int8_t* src = g.classes.data() + static_cast<size_t>(y) * g.width;
    for (int x = 0; x < g.width; ++x) row[x] = lut[src[x] & 3];
  }
}

mrpt::maps::COccupancyGridMap2D sized_map(const NavGrid& g) {
  const double r = g.resolution_m;
  return mrpt::maps::COccupancyGridMap2D(static_cast<float>(g.x_min_m), static_cast<float>(g.x_min_m + g.width * r),
                                         static_cast<float>(g.y_min_m), static_cast<float>(g.y_min_m + g.height * r),
                                         static_cast<float>(r));
}

}  // namespace

mrpt::maps::COccupancyGridMap2D to_occupancy_grid(const NavGrid& g) {
  mrpt::maps::COccupancyGridMap2D map = sized_map(g);
  fill_occupancy(g, map);
  return map;
}

std::vector<uint8_t> deflate_runs(const uint8_t* data, size_t n) {
  z_stream zs{};
  if (deflateInit2(&zs, 1, Z_DEFLATED, 15, 8, Z_RLE) != Z_OK) throw std::runtime_error("zlib: init failed");
  std::vector<uint8_t> out(deflateBound(&zs, static_cast<uLong>(n)));
  zs.next_in = const_cast<Bytef*>(data);
  zs.avail_in = static_cast<uInt>(n);
  zs.next_out = out.data();
  zs.avail_out = static_cast<uInt>(out.size());
  const int rc = deflate(&zs, Z_FINISH);
  out.resize(zs.total_out);
  deflateEnd(&zs);
  if (rc != Z_STREAM_END) throw std::runtime_error("zlib: compression failed");
  return out;
}

std::vector<uint8_t> serialize_grid(const mrpt::maps::COccupancyGridMap2D& grid) {
  mrpt::io::CMemoryStream buf;
  auto arch = mrpt::serialization::archiveFrom(buf);
  arch << grid;
  const auto* p = static_cast<const uint8_t*>(buf.getRawBufferData());
  return std::vector<uint8_t>(p, p + buf.getTotalBytesCount());
}

mrpt::maps::COccupancyGridMap2D deserialize_grid(const uint8_t* data, size_t n) {
  mrpt::maps::COccupancyGridMap2D map;
  try {
    mrpt::io::CMemoryStream buf;
    buf.assignMemoryNotOwn(data, n);
    auto arch = mrpt::serialization::archiveFrom(buf);
    arch >> map;
  } catch (const std::exception& e) {
    throw NavGridError(std::string("not an MRPT COccupancyGridMap2D: ") + e.what());
  }
  return map;
}

void NavGridEncoder::encode(const NavGrid& g, const ProjectionParams& p, int64_t snapshot_seq, int64_t utime,
                            bool compress, tiltmap_lcm::nav_grid_t& m) {
  if (g.width != width_ || g.height != height_ || g.x_min_m != x_min_ || g.y_min_m != y_min_ ||
      g.resolution_m != resolution_) {
    map_ = sized_map(g);
    width_ = g.width, height_ = g.height, x_min_ = g.x_min_m, y_min_ = g.y_min_m, resolution_ = g.resolution_m;
  }
  fill_occupancy(g, map_);
  m.utime = utime;
  m.snapshot_seq = snapshot_seq;
  m.robot_size_m = static_cast<float>(p.robot_size_m);
  m.step_height_m = static_cast<float>(p.step_height_m);
  m.resolution_m = static_cast<float>(g.resolution_m);
  m.x_min_m = static_cast<float>(g.x_min_m);
  m.y_min_m = static_cast<float>(g.y_min_m);
  m.width = g.width;
  m.height = g.height;
  std::vector<uint8_t> mrpt_bytes = serialize_grid(map_);
  const auto* cls = reinterpret_cast<const uint8_t*>(g.classes.data());
  if (compress) {
    m.encoding = 1;  // mls_snapshot_t.ZLIB
    m.mrpt_gridmap = deflate_runs(mrpt_bytes.data(), mrpt_bytes.size());
    m.classes = deflate_runs(cls, g.classes.size());
  } else {
    m.encoding = 0;
    m.mrpt_gridmap = std::move(mrpt_bytes);
    m.classes.assign(cls, cls + g.classes.size());
  }
  m.n_mrpt_bytes = static_cast<int32_t>(m.mrpt_gridmap.size());
  m.n_class_bytes = static_cast<int32_t>(m.classes.size());
  for (int c = 0; c < 4; ++c) m.counts[c] = g.counts[c];
  constexpr float kNaN = std::numeric_limits<float>::quiet_NaN();
  m.status = static_cast<int8_t>(g.status);
  m.status_detail = g.status_detail;
  m.robot_x_m = p.has_pose ? static_cast<float>(p.robot_x_m) : kNaN;
  m.robot_y_m = p.has_pose ? static_cast<float>(p.robot_y_m) : kNaN;
  m.ground_z_m = g.robot_ground_z;
  m.max_slope_deg = p.ground == GroundRule::kReachable ? static_cast<float>(p.max_slope_deg) : kNaN;
}

tiltmap_lcm::nav_grid_t make_nav_grid_message(const NavGrid& g, const ProjectionParams& p, int64_t snapshot_seq,
                                              int64_t utime, bool compress) {
  tiltmap_lcm::nav_grid_t m;
  NavGridEncoder().encode(g, p, snapshot_seq, utime, compress, m);
  return m;
}

DecodedNavGrid decode_nav_grid_message(const tiltmap_lcm::nav_grid_t& m) {
  if (m.width <= 0 || m.height <= 0 || static_cast<int64_t>(m.width) * m.height > kMaxCells)
    throw NavGridError("bad grid size");
  if (!(std::isfinite(m.resolution_m) && m.resolution_m > 0 && std::isfinite(m.x_min_m) && std::isfinite(m.y_min_m)))
    throw NavGridError("bad grid geometry");
  if (m.status < static_cast<int8_t>(GridStatus::kOk) || m.status > static_cast<int8_t>(GridStatus::kOffMap))
    throw NavGridError("unknown status " + std::to_string(m.status));
  if (m.n_mrpt_bytes != static_cast<int32_t>(m.mrpt_gridmap.size()) ||
      m.n_class_bytes != static_cast<int32_t>(m.classes.size()))
    throw NavGridError("blob sizes disagree with their counts");
  std::vector<uint8_t> mrpt_bytes, cls;
  if (m.encoding == 1) {
    try {
      if (!m.mrpt_gridmap.empty())
        mrpt_bytes = zlib_decompress(m.mrpt_gridmap.data(), m.mrpt_gridmap.size(), kMaxGridBlobBytes);
      cls = zlib_decompress(m.classes.data(), m.classes.size(), kMaxGridBlobBytes);
    } catch (const std::exception& e) {
      throw NavGridError(std::string("zlib: ") + e.what());
    }
  } else if (m.encoding == 0) {
    mrpt_bytes = m.mrpt_gridmap;
    cls = m.classes;
  } else {
    throw NavGridError("unknown encoding " + std::to_string(m.encoding));
  }
  const size_t n = static_cast<size_t>(m.width) * m.height;
  if (cls.size() != n) throw NavGridError("class raster size disagrees with width * height");
  DecodedNavGrid d;
  d.grid.resolution_m = m.resolution_m;
  d.grid.x_min_m = m.x_min_m;
  d.grid.y_min_m = m.y_min_m;
  d.grid.width = m.width;
  d.grid.height = m.height;
  d.grid.status = static_cast<GridStatus>(m.status);
  d.grid.status_detail = m.status_detail;
  d.grid.robot_ground_z = m.ground_z_m;
  d.grid.classes.resize(n);
  for (size_t k = 0; k < n; ++k) {
    const int8_t c = static_cast<int8_t>(cls[k]);
    if (c < kUnknown || c > kNegative) throw NavGridError("class value out of range");
    d.grid.classes[k] = c;
    ++d.grid.counts[static_cast<size_t>(c)];
  }
  if (mrpt_bytes.empty()) {
    d.occupancy = to_occupancy_grid(d.grid);
    d.occupancy_from_classes = true;
    return d;
  }
  d.occupancy = deserialize_grid(mrpt_bytes.data(), mrpt_bytes.size());
  if (static_cast<int>(d.occupancy.getSizeX()) != m.width || static_cast<int>(d.occupancy.getSizeY()) != m.height)
    throw NavGridError("MRPT grid size disagrees with the message");
  return d;
}

}  // namespace tiltmap::projection2d
