#include "mls_grid.h"

#include <algorithm>
#include <cstddef>
#include <cstring>
#include <limits>
#include <type_traits>

#include "ray_traversal.h"
#include "tiltmap/simd.h"

namespace tiltmap::mls {
namespace {
// floor() as an integer without libm's call (it is not inlined without SSE4.1); |v| < 2^62.
inline int64_t floor_to_int(double v) {
  const int64_t t = static_cast<int64_t>(v);
  return t - (static_cast<double>(t) > v);
}
constexpr double kCellLimit = 1e15;  // cell coordinates beyond this are refused, never cast
}  // namespace

const char* reject_name(Reject r) {
  switch (r) {
    case Reject::kNone:
      return "none";
    case Reject::kNonFinite:
      return "nonfinite";
    case Reject::kVariance:
      return "variance";
    case Reject::kBounds:
      return "bounds";
    case Reject::kRange:
      return "range";
    case Reject::kMemory:
      return "memory";
  }
  return "?";
}

MlsGrid::MlsGrid(const Options& options) : opt_(options) {
  inv_cell_ = 1.0 / opt_.cell_size_m;
  band_pad_mm_ = static_cast<int32_t>(std::ceil(opt_.cell_size_m * 1000.0 / 8.0)) + 2;
  vertical_radius_ = static_cast<float>(opt_.vertical_carve_radius_cells * opt_.cell_size_m);
  min_cell_i_ = -static_cast<int64_t>(opt_.growth_cells);
  min_cell_j_ = -static_cast<int64_t>(opt_.growth_cells);
  max_cell_i_ = static_cast<int64_t>(opt_.length_of_grid) + opt_.growth_cells;
  max_cell_j_ = static_cast<int64_t>(opt_.width_of_grid) + opt_.growth_cells;
  clear();
}

void MlsGrid::clear() {
  cells_.clear();
  cells_.shrink_to_fit();
  dir_.clear();
  dir_.shrink_to_fit();
  dir_ti0_ = dir_tj0_ = dir_ni_ = dir_nj_ = 0;
  blocks_.clear();
  blocks_.shrink_to_fit();
  free_head_ = kNone;
  live_blocks_ = 0;
  Stats fresh;
  fresh.points_in = stats_.points_in;  // the input counters survive a CLEAR; the map does not
  fresh.rejected_nonfinite = stats_.rejected_nonfinite;
  fresh.rejected_variance = stats_.rejected_variance;
  fresh.rejected_bounds = stats_.rejected_bounds;
  fresh.rejected_range = stats_.rejected_range;
  fresh.rejected_memory = stats_.rejected_memory;
  stats_ = fresh;
}

int16_t MlsGrid::to_mm_lo(double z) {
  const double v = std::clamp(z * 1000.0, -32767.0, 32767.0);
  return v == v ? static_cast<int16_t>(floor_to_int(v)) : 0;
}
int16_t MlsGrid::to_mm_hi(double z) {
  const double v = std::clamp(z * 1000.0, -32767.0, 32767.0);
  return v == v ? static_cast<int16_t>(-floor_to_int(-v)) : 0;
}

// ------------------------------------------------------------------------------------ storage
int32_t MlsGrid::tile_of(int64_t ti, int64_t tj) const {
  int64_t a = ti - dir_ti0_, b = tj - dir_tj0_;
  if (a < 0 || b < 0 || a >= dir_ni_ || b >= dir_nj_) return kNone;
  return dir_[static_cast<size_t>(b * dir_ni_ + a)];
}

void MlsGrid::grow_directory(int64_t ti, int64_t tj) {
  int64_t ti0 = dir_ni_ ? std::min(dir_ti0_, ti - 2) : ti - 2;
  int64_t tj0 = dir_nj_ ? std::min(dir_tj0_, tj - 2) : tj - 2;
  int64_t ti1 = dir_ni_ ? std::max(dir_ti0_ + dir_ni_, ti + 3) : ti + 3;
  int64_t tj1 = dir_nj_ ? std::max(dir_tj0_ + dir_nj_, tj + 3) : tj + 3;
  std::vector<int32_t> dir(static_cast<size_t>((ti1 - ti0) * (tj1 - tj0)), kNone);
  for (int64_t b = 0; b < dir_nj_; ++b)
    for (int64_t a = 0; a < dir_ni_; ++a)
      dir[static_cast<size_t>((b + dir_tj0_ - tj0) * (ti1 - ti0) + (a + dir_ti0_ - ti0))] =
          dir_[static_cast<size_t>(b * dir_ni_ + a)];
  dir_.swap(dir);
  dir_ti0_ = ti0;
  dir_tj0_ = tj0;
  dir_ni_ = ti1 - ti0;
  dir_nj_ = tj1 - tj0;
}

Cell* MlsGrid::tile_cells(int64_t ti, int64_t tj) {
  int64_t a = ti - dir_ti0_, b = tj - dir_tj0_;
  if (a < 0 || b < 0 || a >= dir_ni_ || b >= dir_nj_) {
    grow_directory(ti, tj);
    a = ti - dir_ti0_;
    b = tj - dir_tj0_;
  }
  int32_t& tile = dir_[static_cast<size_t>(b * dir_ni_ + a)];
  if (tile == kNone) {
    tile = static_cast<int32_t>(cells_.size() / kTileCells);
    cells_.resize(cells_.size() + kTileCells);
  }
  return &cells_[static_cast<size_t>(tile) * kTileCells];
}

Cell& MlsGrid::touch(int64_t i, int64_t j) {
  Cell* base = tile_cells(i >> kTileBits, j >> kTileBits);
  return base[local_index(i, j)];
}

const Cell* MlsGrid::cell(int64_t i, int64_t j) const {
  int32_t tile = tile_of(i >> kTileBits, j >> kTileBits);
  if (tile == kNone) return nullptr;
  const size_t local = static_cast<size_t>((i & (kTileSide - 1)) | ((j & (kTileSide - 1)) << kTileBits));
  return &cells_[static_cast<size_t>(tile) * kTileCells + local];
}

bool MlsGrid::touched_range(int64_t& i0, int64_t& j0, int64_t& i1, int64_t& j1) const {
  // Computed when asked (snapshots), so the insertion loop does not pay for it per cell.
  bool any = false;
  for (int64_t b = 0; b < dir_nj_; ++b) {
    for (int64_t a = 0; a < dir_ni_; ++a) {
      const int32_t tile = dir_[static_cast<size_t>(b * dir_ni_ + a)];
      if (tile == kNone) continue;
      const Cell* base = &cells_[static_cast<size_t>(tile) * kTileCells];
      for (int k = 0; k < kTileCells; ++k) {
        if (base[k].head == kNone && !base[k].observed()) continue;
        // tile indices can be negative (the map grows both ways): multiply, never shift them
        const int64_t i = (dir_ti0_ + a) * kTileSide + (k & (kTileSide - 1));
        const int64_t j = (dir_tj0_ + b) * kTileSide + (k >> kTileBits);
        if (!any) {
          i0 = i1 = i;
          j0 = j1 = j;
          any = true;
        }
        i0 = std::min(i0, i);
        i1 = std::max(i1, i);
        j0 = std::min(j0, j);
        j1 = std::max(j1, j);
      }
    }
  }
  return any;
}

int32_t MlsGrid::new_block() {
  ++live_blocks_;
  if (free_head_ != kNone) {
    int32_t b = free_head_;
    free_head_ = blocks_[static_cast<size_t>(b)].next;
    return b;
  }
  if (blocks_.size() == blocks_.capacity())
    blocks_.reserve(blocks_.capacity() + std::max<size_t>(4096, blocks_.capacity() / 4));
  blocks_.emplace_back();
  return static_cast<int32_t>(blocks_.size() - 1);
}

void MlsGrid::free_block(int32_t index) {
  --live_blocks_;
  blocks_[static_cast<size_t>(index)].next = free_head_;
  blocks_[static_cast<size_t>(index)].hits_kind = 0;
  free_head_ = index;
}

size_t MlsGrid::memory_bytes() const {
  return sizeof(*this) + cells_.capacity() * sizeof(Cell) + dir_.capacity() * sizeof(int32_t) +
         blocks_.capacity() * sizeof(Block);
}

void MlsGrid::refresh_band(Cell& c) const {
  if (c.head == kNone) {
    c.blocks_lo_mm = INT16_MAX;
    c.blocks_hi_mm = INT16_MIN;
    return;
  }
  float lo = blocks_[static_cast<size_t>(c.head)].bottom, hi = lo;
  for (int32_t k = c.head; k != kNone; k = blocks_[static_cast<size_t>(k)].next) {
    const Block& b = blocks_[static_cast<size_t>(k)];
    lo = std::min({lo, b.bottom, b.z});
    hi = std::max({hi, b.top, b.z});
  }
  c.blocks_lo_mm = padded_lo(to_mm_lo(lo));
  c.blocks_hi_mm = padded_hi(to_mm_hi(hi));
}

// The band's ends rounded outwards by 1 mm and widened by the pad, kept inside the empty cell's
// sentinels (INT16_MAX..INT16_MIN), which no height within max_abs_z_m can pass.
int16_t MlsGrid::padded_lo(int16_t mm) const {
  return static_cast<int16_t>(std::max<int32_t>(-32767, int32_t{mm} - 1 - band_pad_mm_));
}
int16_t MlsGrid::padded_hi(int16_t mm) const {
  return static_cast<int16_t>(std::min<int32_t>(32766, int32_t{mm} + 1 + band_pad_mm_));
}

// A point only ever widens its cell's band (a Kalman mean moving inwards leaves it a little wide:
// the band is a filter, wide is safe); carving, which can narrow it, recomputes it.
void MlsGrid::widen_band(Cell& c, const Block& b) const {
  c.blocks_lo_mm = std::min<int16_t>(c.blocks_lo_mm, padded_lo(to_mm_lo(std::min(b.bottom, b.z))));
  c.blocks_hi_mm = std::max<int16_t>(c.blocks_hi_mm, padded_hi(to_mm_hi(std::max(b.top, b.z))));
}

// ------------------------------------------------------------------------------------ insertion
float MlsGrid::carve_margin(float variance) const {
  return static_cast<float>(std::max(opt_.carve_margin_cells * opt_.cell_size_m,
                                     opt_.carve_margin_sigmas * std::sqrt(static_cast<double>(variance))));
}

// Where the beam's free part ends, for blocks that have a position (vertical, young patch): the
// same margin as the cells', measured along the beam to the block's mean.  (A margin of 3.5σ
// there gave 0.986 instead of 0.978 ray consistency on the noisy office but left 7 % of a
// vanished box's foot behind; 4.2σ: 0.992 and 18 %.)
// t_stop: where the cells' carving stops, as a fraction of the traversed segment (see insert).
RayLine MlsGrid::free_line(const float o[3], const float p[3], double t_stop, double back) {
  return RayLine::of(o, p, std::max(0.0, t_stop) * back);
}

Reject MlsGrid::insert(const float o[3], const float p[3], float variance) {
  ++stats_.points_in;
  for (int k = 0; k < 3; ++k) {
    if (!std::isfinite(o[k]) || !std::isfinite(p[k])) {
      ++stats_.rejected_nonfinite;
      return Reject::kNonFinite;
    }
  }
  if (!std::isfinite(variance) || !(variance > 0.0f)) {
    ++stats_.rejected_variance;
    return Reject::kVariance;
  }
  if (std::fabs(o[2]) > opt_.max_abs_z_m || std::fabs(p[2]) > opt_.max_abs_z_m) {
    ++stats_.rejected_bounds;
    return Reject::kBounds;
  }
  const double dx = static_cast<double>(p[0]) - o[0], dy = static_cast<double>(p[1]) - o[1],
               dz = static_cast<double>(p[2]) - o[2];
  const double len = std::sqrt(dx * dx + dy * dy + dz * dz);
  if (!(len <= opt_.max_range_m)) {
    ++stats_.rejected_range;
    return Reject::kRange;
  }
  // The segment traversed ends a hair before the hit (boundary_epsilon_m), in cell units.
  const double back = len > opt_.boundary_epsilon_m ? 1.0 - opt_.boundary_epsilon_m / len : 1.0;
  const double fox = (o[0] - opt_.origin_x_m) * inv_cell_, foy = (o[1] - opt_.origin_y_m) * inv_cell_;
  const double fpx = fox + back * dx * inv_cell_, fpy = foy + back * dy * inv_cell_;
  // (far beyond any grid: refused before a cast to integer could overflow)
  if (!(std::fabs(fox) < kCellLimit && std::fabs(foy) < kCellLimit && std::fabs(fpx) < kCellLimit &&
        std::fabs(fpy) < kCellLimit)) {
    ++stats_.rejected_bounds;
    return Reject::kBounds;
  }
  const int64_t io = floor_to_int(fox), jo = floor_to_int(foy);
  const int64_t ie = floor_to_int(fpx), je = floor_to_int(fpy);
  if (!in_bounds(io, jo) || !in_bounds(ie, je)) {
    ++stats_.rejected_bounds;
    return Reject::kBounds;
  }
  // A hostile stream of far-flung points must not allocate without bound: a ray that could need
  // more tiles than are left is refused (a bound on the tiles it can cross, cheap to compute).
  {
    const int64_t tiles = static_cast<int64_t>(cells_.size() / kTileCells);
    const int64_t span =
        std::llabs((ie >> kTileBits) - (io >> kTileBits)) + std::llabs((je >> kTileBits) - (jo >> kTileBits)) + 1;
    if (tiles + span > opt_.max_tiles && !(tile_of(ie >> kTileBits, je >> kTileBits) != kNone && span == 1)) {
      bool all_allocated = true;  // near the cap: allowed only if it stays in allocated tiles
      traverse_cells(fox, foy, fpx, fpy, [&](int64_t a, int64_t b, double, double) {
        all_allocated = tile_of(a >> kTileBits, b >> kTileBits) != kNone;
        return all_allocated;
      });
      if (!all_allocated) {
        ++stats_.rejected_memory;
        return Reject::kMemory;
      }
    }
  }
  const float oz = o[2], seg_dz = static_cast<float>(back * dz), pz = p[2];
  const double t_stop = len > 0 ? 1.0 - carve_margin(variance) / (back * len) : 0.0;
  // The traversal of ray_traversal.h (every cell the segment crosses, in order, the same choice at
  // a corner), specialised for speed: t runs in fixed point (units of 2^-32), heights in mm/1024
  // (an arithmetic shift by 10 floors them to mm) and come from t by one multiply; the
  // cell is an offset into cells_ moved by ±1 or ±kTileSide, and the tile directory is consulted
  // only at the t where the ray leaves a tile.  No end guard is needed: the segment ends
  // boundary_epsilon_m short of the hit, so every crossing it makes has t <= 1 - ε/len while the
  // next one of either axis has t >= 1, a gap far above the fixed point's rounding.
  const double ddx = fpx - fox, ddy = fpy - foy;
  const double inf = std::numeric_limits<double>::infinity();
  const int step_i = ddx > 0 ? 1 : -1, step_j = ddy > 0 ? 1 : -1;
  const double delta_i = ddx != 0 ? 1.0 / std::fabs(ddx) : inf, delta_j = ddy != 0 ? 1.0 / std::fabs(ddy) : inf;
  const double next_i = ddx > 0   ? (static_cast<double>(io) + 1 - fox) * delta_i
                        : ddx < 0 ? (fox - static_cast<double>(io)) * delta_i
                                  : inf;
  const double next_j = ddy > 0   ? (static_cast<double>(jo) + 1 - foy) * delta_j
                        : ddy < 0 ? (foy - static_cast<double>(jo)) * delta_j
                                  : inf;
  const int64_t n = std::llabs(ie - io) + std::llabs(je - jo);
  constexpr double kT = 4294967296.0;  // 2^32
  constexpr int64_t kFar = INT64_C(1) << 60;
  auto t_fx = [&](double t) { return std::isfinite(t) ? static_cast<int64_t>(std::min(t, 1e6) * kT + 0.5) : kFar; };
  const int64_t ni_fx = t_fx(next_i), nj_fx = t_fx(next_j);
  const RayWalk w{n,
                  t_fx(delta_i),
                  t_fx(delta_j),
                  floor_to_int(oz * 1000.0 * 1024.0 + 0.5) * (INT64_C(1) << 32),   // z0_q
                  static_cast<int64_t>(std::nearbyint(seg_dz * 1000.0 * 1024.0)),  // dz
                  floor_to_int(pz * 1000.0 * 1024.0 + 0.5),                        // pz
                  t_stop > 0 ? static_cast<int64_t>(t_stop * kT) : -1,             // t_stop
                  step_i,
                  step_j,
                  RaySpan{oz, seg_dz, pz, t_stop, free_line(o, p, t_stop, back)}};
  const TilePlace start = enter_tile(io, jo, step_i, step_j, ni_fx, nj_fx, w.di_fx, w.dj_fx);
  const TilePlace end = w.dz_q >= 0 ? walk<true>(w, ni_fx, nj_fx, start) : walk<false>(w, ni_fx, nj_fx, start);
  {  // where the stepping ended is the hit's cell (see above)
    const std::ptrdiff_t local = end.at - end.base;
    if (end.ti * kTileSide + (local & (kTileSide - 1)) != ie || end.tj * kTileSide + (local >> kTileBits) != je)
      ++stats_.traversal_end_mismatch;
  }
  stats_.cells_traversed += n + 1;
  // A block is a height estimate: what the point tells about z is the beam's variance projected
  // on z (a wall hit by a level beam knows its height far better than its range), plus a floor
  // for the beam's angular spread.
  const double sin_elevation = len > 0 ? dz / len : 1.0;
  const float variance_z =
      static_cast<float>(variance * sin_elevation * sin_elevation + opt_.min_sigma_z_m * opt_.min_sigma_z_m);
  add_point(touch(ie, je), p[0], p[1], p[2], variance_z);
  ++stats_.points_inserted;
  return Reject::kNone;
}

MlsGrid::TilePlace MlsGrid::enter_tile(int64_t i, int64_t j, int step_i, int step_j, int64_t ni_fx, int64_t nj_fx,
                                       int64_t di_fx, int64_t dj_fx) {
  constexpr int64_t kFar = INT64_C(1) << 60;
  TilePlace t;
  t.ti = i >> kTileBits;
  t.tj = j >> kTileBits;
  t.base = tile_cells(t.ti, t.tj) - cells_.data();  // may allocate: cells_ may move
  t.at = t.base + static_cast<std::ptrdiff_t>(local_index(i, j));
  const int64_t li = i & (kTileSide - 1), lj = j & (kTileSide - 1);
  const int64_t room_i = step_i > 0 ? kTileSide - 1 - li : li, room_j = step_j > 0 ? kTileSide - 1 - lj : lj;
  const int64_t out_i = ni_fx >= kFar ? kFar : ni_fx + room_i * di_fx;
  const int64_t out_j = nj_fx >= kFar ? kFar : nj_fx + room_j * dj_fx;
  t.t_leave_fx = std::min(out_i, out_j);
  return t;
}

// The carve of the ray's span in one cell, t_enter..t_exit in units of 2^-32 of the segment.
void MlsGrid::carve_span(Cell& c, int64_t t_enter_fx, int64_t t_exit_fx, bool end_cell, const RaySpan& r) {
  constexpr double kT = 4294967296.0;
  const double t_enter = static_cast<double>(t_enter_fx) / kT;
  const double t_exit = std::min(static_cast<double>(t_exit_fx) / kT, 1.0);
  const float za = r.oz + static_cast<float>(t_enter) * r.seg_dz;
  const float zc = r.oz + static_cast<float>(std::min(t_exit, r.t_stop)) * r.seg_dz;
  carve_cell(c, std::min(za, zc), std::max(za, zc), end_cell, r.pz, r.line);
}

// The cells of one ray (see insert): its own function so that the loop's state, all locals
// here, lives in registers.  kRising: the ray's height grows with t (it is monotonic), so which
// end of a cell's span is lower is known.  Returns where it ended (the hit's cell).
template <bool kRising>
MlsGrid::TilePlace MlsGrid::walk(const RayWalk& w, int64_t ni_fx, int64_t nj_fx, TilePlace tile) {
  constexpr int64_t kT_fx = INT64_C(1) << 32;
  // The step to the next cell, in bytes.
  const std::ptrdiff_t move_i = static_cast<std::ptrdiff_t>(w.step_i) * std::ptrdiff_t{sizeof(Cell)};
  const std::ptrdiff_t move_j = static_cast<std::ptrdiff_t>(w.step_j) * kTileSide * std::ptrdiff_t{sizeof(Cell)};
  const int64_t di_fx = w.di_fx, dj_fx = w.dj_fx, z0_q = w.z0_q, dz_q = w.dz_q;
  const int64_t t_stop_fx = w.t_stop_fx;
  Cell* cells = cells_.data();
  char* at = reinterpret_cast<char*>(cells + tile.at);  // the cell the ray is in
  // One cell's visit, heights floored to mm (an arithmetic shift by 10).  Unconditional stores:
  // whether a beam widens a cell's band is a coin toss.  The blocks' band is tested in mm too: a
  // floor loses under 1 mm, the band's pad (band_pad_mm_, already in it) has 2 to spare, so the
  // test passes whenever the exact one would (carve_span then decides exactly).  An empty cell's
  // band (INT16_MAX..INT16_MIN) fails it for any height within max_abs_z_m, so no test of c.head
  // is needed.
  auto visit = [&](Cell& c, int64_t t_enter_fx, int64_t t_exit_fx, int32_t lo_mm, int32_t hi_mm, bool end_cell) {
    c.observed_lo_mm = static_cast<int16_t>(std::min<int32_t>(lo_mm, c.observed_lo_mm));
    c.observed_hi_mm = static_cast<int16_t>(std::max<int32_t>(hi_mm + 1, c.observed_hi_mm));
    if (hi_mm >= c.blocks_lo_mm && lo_mm <= c.blocks_hi_mm && t_enter_fx < t_stop_fx)
      carve_span(c, t_enter_fx, t_exit_fx, end_cell, w.span);  // touches blocks only: cells_ stays
  };
  // One step: the cell entered at (t_in, z_in) is visited and left; where it was left comes back
  // in (t_out, z_out).  Two steps per turn of the loop, the roles swapped, so that no copy of t
  // and z from one cell to the next is needed.
  auto step = [&](int64_t t_in, int32_t z_in, int64_t & t_out, int32_t & z_out) __attribute__((always_inline)) {
    // Along i or j is a coin toss on diagonal rays: no branch may depend on it.  Every choice
    // (the t the cell is left at, which crossing moves on, the step in memory) is a conditional
    // move on one compare; on x86-64 written as such, because GCC turns the sums into branches
    // (1.6 M mispredictions a sweep, cachegrind) or, given masks, spends five instructions on each.
    int64_t ni_next = ni_fx + di_fx, nj_next = nj_fx + dj_fx;
    std::ptrdiff_t move = move_j;
#if defined(TILTMAP_X86_ASM)
    int64_t t = nj_fx;
    asm("cmp %[nj], %[ni]\n\t"  // along i: ni <= nj
        "cmovle %[ni], %[t]\n\t"
        "cmovg %[ni], %[ni_next]\n\t"
        "cmovle %[nj], %[nj_next]\n\t"
        "cmovle %[move_i], %[move]"
        // early clobber: t starts as nj, and must not share nj's register
        : [t] "+&r"(t), [ni_next] "+&r"(ni_next), [nj_next] "+&r"(nj_next), [move] "+&r"(move)
        : [ni] "r"(ni_fx), [nj] "r"(nj_fx), [move_i] "rm"(move_i)
        : "cc");
    t_out = t;
#else
    const bool along_i = ni_fx <= nj_fx;
    t_out = along_i ? ni_fx : nj_fx;
    if (along_i) {
      nj_next = nj_fx;
      move = move_i;
    } else {
      ni_next = ni_fx;
    }
#endif
    // (z0 + ((t dz) >> 32)) >> 10 in one shift: the same floor.  |z0_q| < 2^57 and |t dz| < 2^58
    // for heights within 32 m and t_out < 1: no overflow.
    z_out = static_cast<int32_t>((z0_q + t_out * dz_q) >> 42);
    Cell& c = *reinterpret_cast<Cell*>(at);
    if constexpr (kRising)
      visit(c, t_in, t_out, z_in, z_out, false);
    else
      visit(c, t_in, t_out, z_out, z_in, false);
    ni_fx = ni_next;
    nj_fx = nj_next;
    if (__builtin_expect(t_out != tile.t_leave_fx, 1)) {
      at += move;
    } else {  // into the next tile: this cell's coordinates from its place in the tile, one step
      const std::ptrdiff_t local = (reinterpret_cast<Cell*>(at) - cells) - tile.base;
      const bool along_i = move == move_i;  // (one cell and one row apart: never equal)
      const int64_t ci = tile.ti * kTileSide + (local & (kTileSide - 1)) + (along_i ? w.step_i : 0);
      const int64_t cj = tile.tj * kTileSide + (local >> kTileBits) + (along_i ? 0 : w.step_j);
      tile = enter_tile(ci, cj, w.step_i, w.step_j, ni_fx, nj_fx, di_fx, dj_fx);  // may allocate
      cells = cells_.data();
      at = reinterpret_cast<char*>(cells + tile.at);
    }
  };
  int64_t t_a = 0, t_b = 0;
  int32_t z_a = static_cast<int32_t>(z0_q >> 42), z_b = z_a;
  int64_t k = w.n;
  for (; k >= 2; k -= 2) {
    step(t_a, z_a, t_b, z_b);
    step(t_b, z_b, t_a, z_a);
  }
  if (k) {
    step(t_a, z_a, t_b, z_b);
    t_a = t_b;
    z_a = z_b;
  }
  const int64_t t_enter_fx = t_a;
  const int32_t z_enter_mm = z_a;
  tile.at = reinterpret_cast<Cell*>(at) - cells;
  const int32_t p_mm = static_cast<int32_t>(w.pz_fx >> 10);
  visit(cells[tile.at], t_enter_fx, kT_fx, std::min(z_enter_mm, p_mm), std::max(z_enter_mm, p_mm), true);
  return tile;
}

// The ray's span [zl, zh] in this cell opens a hole of diameter cell/4 (DESIGN §5).
void MlsGrid::carve_cell(Cell& c, float zl, float zh, bool end_cell, float pz, const RayLine& ray) {
  const float cs = static_cast<float>(opt_.cell_size_m);
  const float pad = cs / 8.0f;
  const float hl = zl - pad, hh = zh + pad;
  int32_t prev = kNone;
  int32_t bi = c.head;
  bool changed = false;
  auto unlink = [&](int32_t index) {
    changed = true;
    int32_t next = blocks_[static_cast<size_t>(index)].next;
    if (prev == kNone)
      c.head = next;
    else
      blocks_[static_cast<size_t>(prev)].next = next;
    free_block(index);
    ++stats_.blocks_deleted;
    return next;
  };
  while (bi != kNone) {
    Block& b = blocks_[static_cast<size_t>(bi)];
    if (b.bottom > hh) break;               // blocks are in height order: nothing above can be touched
    if (end_cell && b.distance(pz) < cs) {  // the block this beam ends in is never carved by it
      prev = bi;
      bi = b.next;
      continue;
    }
    if (b.kind() == kHorizontal) {
      // A patch is deleted only when the beam crosses its level, not when it passes just above
      // (grazing beams over a floor would otherwise eat the floor ahead of their hit).
      // A patch of one or two hits may be the first hits of a wall (it turns vertical with the
      // next one): it sits where its hits are, like a vertical block.
      if (zl <= b.z && b.z <= zh && (b.hits() > opt_.young_patch_hits || ray.passes_near(b.x, b.y, vertical_radius_))) {
        bi = unlink(bi);
      } else {
        prev = bi;
        bi = b.next;
      }
      continue;
    }
    if (b.top < hl || !ray.passes_near(b.x, b.y, vertical_radius_)) {
      prev = bi;
      bi = b.next;
      continue;
    }
    if (hl <= b.bottom && hh >= b.top) {
      bi = unlink(bi);
      continue;
    }
    changed = true;
    if (hl <= b.bottom) {  // cut the bottom
      b.bottom = hh;
      ++stats_.blocks_cut;
    } else if (hh >= b.top) {  // cut the top: lower the top and the mean
      b.top = hl;
      ++stats_.blocks_cut;
    } else {  // split in two around the hole
      Block upper = b;
      upper.bottom = hh;
      const float span = b.top - b.bottom;
      const uint32_t hits = b.hits();
      uint32_t up_hits = static_cast<uint32_t>(std::lround(hits * (upper.top - upper.bottom) / span));
      up_hits = std::clamp<uint32_t>(up_hits, 1, std::max<uint32_t>(hits, 1));
      upper.set(up_hits, kVertical);
      upper.z = std::clamp(b.z, upper.bottom, upper.top);
      b.top = hl;
      b.set(std::max<uint32_t>(1, hits > up_hits ? hits - up_hits : 1), kVertical);
      b.z = std::clamp(b.z, b.bottom, b.top);
      ++stats_.blocks_split;
      ++stats_.blocks_created;
      int32_t ui = new_block();  // may move blocks_: use indices from here on
      upper.next = blocks_[static_cast<size_t>(bi)].next;
      blocks_[static_cast<size_t>(ui)] = upper;
      blocks_[static_cast<size_t>(bi)].next = ui;
      if (blocks_[static_cast<size_t>(bi)].top - blocks_[static_cast<size_t>(bi)].bottom < cs) {
        unlink(bi);
      } else {
        prev = bi;
      }
      if (upper.top - upper.bottom < cs) {
        bi = unlink(ui);
      } else {
        prev = ui;
        bi = upper.next;
      }
      continue;
    }
    b.z = std::clamp(b.z, b.bottom, b.top);
    if (b.top - b.bottom < cs) {  // a vertical block left shorter than a cell is gone
      bi = unlink(bi);
    } else {
      prev = bi;
      bi = b.next;
    }
  }
  if (changed) refresh_band(c);
}

void MlsGrid::kalman(Block& b, float px, float py, float pz, float variance) {
  if (b.kind() == kHorizontal) {
    // Within a cell of the mean but beyond 3σ of the innovation: a vertical structure (DESIGN §5).
    const float gate = 3.0f * std::sqrt(b.variance + variance);
    if (std::fabs(pz - b.z) > gate) {
      b.set(b.hits(), kVertical);
      b.bottom = std::min(b.z, pz);
      b.top = std::max(b.z, pz);
    }
  }
  const float k = b.variance / (b.variance + variance);
  b.x += k * (px - b.x);
  b.y += k * (py - b.y);
  b.z += k * (pz - b.z);
  b.variance = (1.0f - k) * b.variance;
  if (b.kind() == kVertical) {
    b.bottom = std::min(b.bottom, pz);
    b.top = std::max(b.top, pz);
  } else {
    b.bottom = b.top = b.z;
  }
  b.set(b.hits() + 1, b.kind());
}

namespace {
// Information-weighted fusion of two blocks' means; the union of their spans.
void fuse_into(Block& a, const Block& b) {
  const float wa = 1.0f / a.variance, wb = 1.0f / b.variance, w = wa + wb;
  a.x = (a.x * wa + b.x * wb) / w;
  a.y = (a.y * wa + b.y * wb) / w;
  a.z = (a.z * wa + b.z * wb) / w;
  a.variance = 1.0f / w;
  a.bottom = std::min(a.bottom, b.bottom);
  a.top = std::max(a.top, b.top);
  const bool vertical = a.kind() == kVertical || b.kind() == kVertical || a.top > a.bottom;
  a.set(a.hits() + b.hits(), vertical ? kVertical : kHorizontal);
  if (!vertical) a.bottom = a.top = a.z;
}
}  // namespace

void MlsGrid::add_point(Cell& c, float px, float py, float pz, float variance) {
  const float cs = static_cast<float>(opt_.cell_size_m);
  int32_t prev = kNone;
  int32_t bi = c.head;
  while (bi != kNone) {
    const Block& b = blocks_[static_cast<size_t>(bi)];
    if (b.distance(pz) < cs || b.bottom > pz) break;
    prev = bi;
    bi = b.next;
  }
  if (bi == kNone || blocks_[static_cast<size_t>(bi)].distance(pz) >= cs) {
    // A new horizontal patch, linked in height order before `bi`.
    int32_t ni = new_block();
    Block& nb = blocks_[static_cast<size_t>(ni)];
    nb.x = px;
    nb.y = py;
    nb.z = nb.bottom = nb.top = pz;
    nb.variance = variance;
    nb.set(1, kHorizontal);
    nb.next = bi;
    if (prev == kNone)
      c.head = ni;
    else
      blocks_[static_cast<size_t>(prev)].next = ni;
    ++stats_.blocks_created;
    widen_band(c, nb);
    return;
  }
  // Two blocks (less than 2·cell apart) that the point joins become one.
  Block& b = blocks_[static_cast<size_t>(bi)];
  while (b.next != kNone && blocks_[static_cast<size_t>(b.next)].distance(pz) < cs) {
    int32_t other = b.next;
    fuse_into(b, blocks_[static_cast<size_t>(other)]);
    b.set(b.hits(), kVertical);
    b.next = blocks_[static_cast<size_t>(other)].next;
    free_block(other);
    ++stats_.blocks_merged;
  }
  const bool was_horizontal = b.kind() == kHorizontal;
  kalman(b, px, py, pz, variance);
  if (was_horizontal && b.kind() == kVertical) ++stats_.became_vertical;
  widen_band(c, b);  // fused blocks span no more than their union: the band only widens
}

// ------------------------------------------------------------------------------------ restore, merge
void MlsGrid::append_block(int64_t i, int64_t j, const Block& incoming) {
  Cell& c = touch(i, j);
  int32_t ni = new_block();
  Block& nb = blocks_[static_cast<size_t>(ni)];
  nb = incoming;
  nb.next = kNone;
  if (c.head == kNone) {
    c.head = ni;
  } else {
    int32_t bi = c.head;
    while (blocks_[static_cast<size_t>(bi)].next != kNone) bi = blocks_[static_cast<size_t>(bi)].next;
    blocks_[static_cast<size_t>(bi)].next = ni;
  }
  refresh_band(c);
}

void MlsGrid::set_observed_mm(int64_t i, int64_t j, int16_t lo_mm, int16_t hi_mm) {
  Cell& c = touch(i, j);
  c.observed_lo_mm = std::min(c.observed_lo_mm, lo_mm);
  c.observed_hi_mm = std::max(c.observed_hi_mm, hi_mm);
}

void MlsGrid::fuse_block(Cell& c, const Block& incoming) {
  const float cs = static_cast<float>(opt_.cell_size_m);
  auto gap = [](const Block& a, const Block& b) {
    return std::max(0.0f, std::max(a.bottom - b.top, b.bottom - a.top));
  };
  int32_t prev = kNone, bi = c.head;
  while (bi != kNone) {
    const Block& b = blocks_[static_cast<size_t>(bi)];
    if (gap(b, incoming) < cs || b.bottom > incoming.top) break;
    prev = bi;
    bi = b.next;
  }
  if (bi == kNone || gap(blocks_[static_cast<size_t>(bi)], incoming) >= cs) {
    int32_t ni = new_block();
    Block& nb = blocks_[static_cast<size_t>(ni)];
    nb = incoming;
    nb.next = bi;
    if (prev == kNone)
      c.head = ni;
    else
      blocks_[static_cast<size_t>(prev)].next = ni;
    refresh_band(c);
    return;
  }
  Block& b = blocks_[static_cast<size_t>(bi)];
  fuse_into(b, incoming);
  while (b.next != kNone && gap(blocks_[static_cast<size_t>(b.next)], b) < cs) {
    int32_t other = b.next;
    fuse_into(b, blocks_[static_cast<size_t>(other)]);
    b.next = blocks_[static_cast<size_t>(other)].next;
    free_block(other);
  }
  refresh_band(c);
}

void MlsGrid::merge(const MlsGrid& other) {
  int64_t i0, j0, i1, j1;
  if (!other.touched_range(i0, j0, i1, j1)) return;
  for (int64_t j = j0; j <= j1; ++j) {
    for (int64_t i = i0; i <= i1; ++i) {
      const Cell* oc = other.cell(i, j);
      if (!oc || (oc->head == kNone && !oc->observed())) continue;
      if (oc->observed()) set_observed_mm(i, j, oc->observed_lo_mm, oc->observed_hi_mm);
      for (int32_t b = oc->head; b != kNone; b = other.block(b).next) {
        Block copy = other.block(b);
        fuse_block(touch(i, j), copy);
      }
    }
  }
}

// ------------------------------------------------------------------------------------ queries
bool MlsGrid::traversable(int64_t i, int64_t j, const Block& b) const {
  if (b.kind() != kHorizontal) return false;
  int n = 0;
  for (int dj = -1; dj <= 1; ++dj) {
    for (int di = -1; di <= 1; ++di) {
      if (!di && !dj) continue;
      const Cell* c = cell(i + di, j + dj);
      if (!c) continue;
      for (int32_t k = c->head; k != kNone; k = block(k).next) {
        const Block& nb = block(k);
        if (nb.kind() == kHorizontal && std::fabs(nb.z - b.z) <= opt_.traversable_step_m) {
          ++n;
          break;
        }
      }
    }
  }
  return n >= opt_.traversable_neighbours;
}

MlsGrid::RayCheck MlsGrid::ray_check(const Beam& beam) const {
  const float* o = beam.origin;
  const float* p = beam.point;
  const double dx = static_cast<double>(p[0]) - o[0], dy = static_cast<double>(p[1]) - o[1],
               dz = static_cast<double>(p[2]) - o[2];
  const double len = std::sqrt(dx * dx + dy * dy + dz * dz);
  if (!(len > 0) || !std::isfinite(len)) return RayCheck::kDegenerate;
  const double back = len > opt_.boundary_epsilon_m ? 1.0 - opt_.boundary_epsilon_m / len : 1.0;
  const double fox = (o[0] - opt_.origin_x_m) * inv_cell_, foy = (o[1] - opt_.origin_y_m) * inv_cell_;
  const double fpx = fox + back * dx * inv_cell_, fpy = foy + back * dy * inv_cell_;
  const int64_t ie = static_cast<int64_t>(std::floor(fpx)), je = static_cast<int64_t>(std::floor(fpy));
  const float cs = static_cast<float>(opt_.cell_size_m);
  const float oz = o[2], seg_dz = static_cast<float>(back * dz), pz = p[2];
  const double t_stop = 1.0 - carve_margin(beam.variance) / (back * len);
  const RayLine line = free_line(o, p, t_stop, back);
  bool free_ok = true, end_ok = false;
  traverse_cells(fox, foy, fpx, fpy, [&](int64_t i, int64_t j, double t0, double t1) {
    const Cell* c = cell(i, j);
    const bool end_cell = (i == ie && j == je);
    if (!c) return true;
    if (end_cell) {
      for (int32_t k = c->head; k != kNone; k = block(k).next)
        if (block(k).distance(pz) <= cs / 2) end_ok = true;
    }
    if (t0 >= t_stop) return true;
    const float za = oz + static_cast<float>(t0) * seg_dz;
    const float zc = oz + static_cast<float>(std::min(t1, t_stop)) * seg_dz;
    const float zl = std::min(za, zc), zh = std::max(za, zc);
    for (int32_t k = c->head; k != kNone; k = block(k).next) {
      const Block& b = block(k);
      if (end_cell && b.distance(pz) < cs) continue;
      const bool occupied = b.kind() == kHorizontal
                                ? (zl <= b.z && b.z <= zh &&
                                   (b.hits() > opt_.young_patch_hits || line.passes_near(b.x, b.y, vertical_radius_)))
                                : (b.bottom <= zh && b.top >= zl && line.passes_near(b.x, b.y, vertical_radius_));
      if (occupied) {
        free_ok = false;
        return false;
      }
    }
    return true;
  });
  return !free_ok ? RayCheck::kTraversedOccupied : !end_ok ? RayCheck::kEndMissing : RayCheck::kConsistent;
}

}  // namespace tiltmap::mls
