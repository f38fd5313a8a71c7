#include "nav_grid_codec.h"

#include <cmath>
#include <string>

#include <mrpt/io/CMemoryStream.h>
#include <mrpt/serialization/CArchive.h>

#include "tiltmap/zlib_codec.h"

namespace tiltmap::projection2d {

float occupancy_of(int8_t c) {
  switch (c) {
    case kFree: return 1.0f;
    case kObstacle:
    case kNegative: return 0.0f;
    default: return 0.5f;
  }
}

mrpt::maps::COccupancyGridMap2D to_occupancy_grid(const NavGrid& g) {
  const double r = g.resolution_m;
  mrpt::maps::COccupancyGridMap2D map(static_cast<float>(g.x_min_m), static_cast<float>(g.x_min_m + g.width * r),
                                      static_cast<float>(g.y_min_m), static_cast<float>(g.y_min_m + g.height * r),
                                      static_cast<float>(r));
  if (static_cast<int>(map.getSizeX()) != g.width || static_cast<int>(map.getSizeY()) != g.height)
    throw NavGridError("MRPT resized the grid to " + std::to_string(map.getSizeX()) + "x" +
                       std::to_string(map.getSizeY()));
  // MRPT stores log-odds; three values only, so convert each once.
  const auto lf = mrpt::maps::COccupancyGridMap2D::p2l(1.0f), lo = mrpt::maps::COccupancyGridMap2D::p2l(0.0f),
             lu = mrpt::maps::COccupancyGridMap2D::p2l(0.5f);
  for (int y = 0; y < g.height; ++y) {
    auto* row = map.getRow(y);
    const int8_t* src = g.classes.data() + static_cast<size_t>(y) * g.width;
    for (int x = 0; x < g.width; ++x) row[x] = src[x] == kFree ? lf : (src[x] == kUnknown ? lu : lo);
  }
  return map;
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

tiltmap_lcm::nav_grid_t make_nav_grid_message(const NavGrid& g, const ProjectionParams& p, int64_t snapshot_seq,
                                              int64_t utime, bool compress) {
  tiltmap_lcm::nav_grid_t m;
  m.utime = utime;
  m.snapshot_seq = snapshot_seq;
  m.robot_size_m = static_cast<float>(p.robot_size_m);
  m.step_height_m = static_cast<float>(p.step_height_m);
  m.resolution_m = static_cast<float>(g.resolution_m);
  m.x_min_m = static_cast<float>(g.x_min_m);
  m.y_min_m = static_cast<float>(g.y_min_m);
  m.width = g.width;
  m.height = g.height;
  std::vector<uint8_t> mrpt_bytes = serialize_grid(to_occupancy_grid(g));
  const auto* cls = reinterpret_cast<const uint8_t*>(g.classes.data());
  if (compress) {
    m.encoding = 1;  // mls_snapshot_t.ZLIB
    m.mrpt_gridmap = zlib_compress(mrpt_bytes.data(), mrpt_bytes.size(), 9);
    m.classes = zlib_compress(cls, g.classes.size(), 9);
  } else {
    m.encoding = 0;
    m.mrpt_gridmap = std::move(mrpt_bytes);
    m.classes.assign(cls, cls + g.classes.size());
  }
  m.n_mrpt_bytes = static_cast<int32_t>(m.mrpt_gridmap.size());
  m.n_class_bytes = static_cast<int32_t>(m.classes.size());
  for (int c = 0; c < 4; ++c) m.counts[c] = g.counts[c];
  return m;
}

DecodedNavGrid decode_nav_grid_message(const tiltmap_lcm::nav_grid_t& m) {
  if (m.width <= 0 || m.height <= 0 || static_cast<int64_t>(m.width) * m.height > kMaxCells)
    throw NavGridError("bad grid size");
  if (!(std::isfinite(m.resolution_m) && m.resolution_m > 0 && std::isfinite(m.x_min_m) && std::isfinite(m.y_min_m)))
    throw NavGridError("bad grid geometry");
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
