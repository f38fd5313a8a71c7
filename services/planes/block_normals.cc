// Normals per block by PCA over its neighbourhood (docs/design.md §6; thesis §6.5 steps 1-3).
//
// Speed: the blocks of each kind are laid out by (j, i) (KindGrid), so the cells i - r ..
// i + r of one row are one contiguous run, split in three (di < 0, di = 0, di > 0) by the dense
// cell table; each block's points' moments sit next to its span, in that order.  A block's
// neighbours' moments go into 9 bins by the signs of (di, dj), from which the full neighbourhood
// and its four halves are sums of bins (no neighbour list, no second pass).  The flatness of each
// comes from the eigenvalues alone (the characteristic cubic: Newton from 0 for the smallest root,
// which converges from below for a positive semi-definite matrix, the other two from the
// quadratic left); the halves are solved flattest floor first, so that the losers stop at a
// lower bound; and only the winner's normal is computed (cross products of the rows of
// C - λ0·I).  No allocation per block.
#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>

#include "cell_index.h"
#include "plane_detector.h"
#include "tiltmap/simd.h"

namespace tiltmap::planes {
namespace {

// First and second moments of a set of points: n, sx, sy, sz, xx, xy, xz, yy, yz, zz.
struct Moments {
  double v[10] = {0, 0, 0, 0, 0, 0, 0, 0, 0, 0};
  inline void add(const Moments& m) {
#if defined(TILTMAP_SSE2)
    // Five packed adds (the same sums, element by element): GCC keeps the loop scalar.
    for (int a = 0; a < 10; a += 2) _mm_storeu_pd(v + a, _mm_add_pd(_mm_loadu_pd(v + a), _mm_loadu_pd(m.v + a)));
#else
    for (int a = 0; a < 10; ++a) v[a] += m.v[a];
#endif
  }
  void add_point(double x, double y, double z) {
    v[0] += 1;
    v[1] += x;
    v[2] += y;
    v[3] += z;
    v[4] += x * x;
    v[5] += x * y;
    v[6] += x * z;
    v[7] += y * y;
    v[8] += y * z;
    v[9] += z * z;
  }
};

// The points a block stands for: its mean, or the bottom, middle and top of a vertical span.
Moments block_moments(const Block& b) {
  Moments m;
  const Eigen::Vector3d c = b.centre();
  if (b.vertical) {
    m.add_point(b.x, b.y, b.z - b.height);
    m.add_point(c.x(), c.y(), c.z());
    m.add_point(b.x, b.y, b.z);
  } else {
    m.add_point(c.x(), c.y(), c.z());
  }
  return m;
}

// The covariance's upper triangle: xx, xy, xz, yy, yz, zz.
struct Cov {
  double a[6];
};

Cov covariance(const Moments& m) {
  const double inv_n = 1.0 / m.v[0];  // one division, not nine (they are most of the time here)
  const double mx = m.v[1] * inv_n, my = m.v[2] * inv_n, mz = m.v[3] * inv_n;
  return {{m.v[4] * inv_n - mx * mx, m.v[5] * inv_n - mx * my, m.v[6] * inv_n - mx * mz, m.v[7] * inv_n - my * my,
           m.v[8] * inv_n - my * mz, m.v[9] * inv_n - mz * mz}};
}

// The characteristic cubic of a set's covariance, det(λI - C) = λ³ - t λ² + c1 λ - c0, and the
// first Newton iterate from 0 for its smallest root, l = c0 / c1 (Newton converges from below for
// a positive semi-definite matrix: every iterate is a lower bound of λ0).
struct Cubic {
  Cov cov;
  double t = 0, c1 = 0, c0 = 0, l = 0;
  // flatness >= this (l <= λ0 and λ1 <= (t - λ0) / 2).
  double flatness_floor() const { return l > 0 ? l / (0.5 * (t - l)) : 0.0; }
};

// False for a set too small or too concentrated to have a plane.
bool prepare_cubic(const Moments& m, Cubic& k) {
  if (m.v[0] < 3) return false;
  k.cov = covariance(m);
  const double xx = k.cov.a[0], xy = k.cov.a[1], xz = k.cov.a[2], yy = k.cov.a[3], yz = k.cov.a[4], zz = k.cov.a[5];
  k.t = xx + yy + zz;
  if (!(k.t > 1e-12)) return false;
  k.c1 = xx * yy - xy * xy + xx * zz - xz * xz + yy * zz - yz * yz;
  k.c0 = xx * (yy * zz - yz * yz) - xy * (xy * zz - yz * xz) + xz * (xy * yz - yy * xz);
  k.l = k.c0 > 0 && k.c1 > 0 ? k.c0 / k.c1 : 0.0;
  return true;
}

// Flatness = the smallest eigenvalue over the middle one (0 for a perfect plane; scale-free, so
// a wall's tall spans do not make it look flat); also the smallest eigenvalue.  False for a
// degenerate set (a line or a point: collinear points fix no plane).
// With `beat`: false as soon as the flatness is sure not to be below it (λ0 >= l for every Newton
// iterate l, and λ1 <= (t - λ0) / 2), which spares losing halves their iterations.
bool solve_flatness(const Cubic& k, double& lambda0, double& flatness, double beat = INFINITY) {
  const double t = k.t, c1 = k.c1, c0 = k.c0;
  double l = k.l;
  if (l > 0) {
    const double half_beat = 0.5 * beat;
    if (l >= half_beat * (t - l)) return false;
    for (int it = 1; it < 60 && !(l <= 1e-14 * t); ++it) {
      const double q = ((l - t) * l + c1) * l - c0;
      const double dq = (3 * l - 2 * t) * l + c1;
      if (!(dq > 0)) break;
      const double step = q / dq;  // <= 0 below the smallest root
      l -= step;
      // Newton's error after a step s is about s^2 |f''/2f'| <= 2 s^2 / λ1, and a set with
      // λ1 < 1e-3 t is refused below: a step under 2e-9 t leaves under 1e-14 t, so the step that
      // would only confirm it is spared.
      if (std::fabs(step) <= 2e-9 * t) break;
      if (l >= half_beat * (t - l)) return false;  // l only grows: already sure to lose
    }
    l = std::clamp(l, 0.0, t / 3);
  }
  const double s = t - l, p = std::max(0.0, c1 - l * s);  // λ1 + λ2, λ1 λ2
  const double root = std::sqrt(std::max(0.0, s * s - 4 * p));
  const double l1 = s + root > 0 ? 2 * p / (s + root) : 0;  // the smaller of the two, stably
  if (l1 < 1e-3 * t) return false;
  lambda0 = l;
  flatness = l / l1;
  return std::isfinite(flatness);
}

// The eigenvector of λ0: the longest cross product of two rows of C - λ0·I.
Eigen::Vector3d smallest_eigenvector(const Cov& c, double l) {
  const Eigen::Vector3d r0(c.a[0] - l, c.a[1], c.a[2]), r1(c.a[1], c.a[3] - l, c.a[4]), r2(c.a[2], c.a[4], c.a[5] - l);
  Eigen::Vector3d best = r0.cross(r1);
  double nb = best.squaredNorm();
  for (const Eigen::Vector3d& v : {Eigen::Vector3d(r0.cross(r2)), Eigen::Vector3d(r1.cross(r2))}) {
    const double nv = v.squaredNorm();
    if (nv > nb) {
      best = v;
      nb = nv;
    }
  }
  if (!(nb > 0)) return Eigen::Vector3d::Zero();
  return best / std::sqrt(nb);
}

}  // namespace

std::vector<Eigen::Vector3d> block_normals(const std::vector<Block>& blocks, const PlaneOptions& opt) {
  const size_t n = blocks.size();
  std::vector<Eigen::Vector3d> normals(n, Eigen::Vector3d::Zero());
  if (n == 0) return normals;
  const int r = std::max(0, opt.radius_cells);
  const double reach = r * opt.cell_size_m;
  // Below this flatness the full neighbourhood is trusted; above it the block may sit on an edge.
  constexpr double kFlatEnough = 0.05;
  // Per position: the span's bottom and its top negated (floats widened once), side by side so
  // that both height tests are one packed compare.
  std::vector<double> span;
  std::vector<Moments> own;
  for (bool vertical : {false, true}) {
    const KindGrid cells(blocks, [&](int k) { return blocks[k].vertical == vertical; });
    const std::vector<int>& order = cells.order();
    const size_t m = order.size();
    const double points_per_block = vertical ? 3 : 1;
    // Per position in `order`: the span (bottom, -top) and the moments.
    span.resize(2 * m);
    own.resize(m);
    for (size_t q = 0; q < m; ++q) {
      const Block& b = blocks[order[q]];
      span[2 * q] = double(b.z - b.height);
      span[2 * q + 1] = -double(b.z);
      own[q] = block_moments(b);
    }
    for (size_t q = 0; q < m; ++q) {
      const int k = order[q];
      const Block& b = blocks[k];
      // Two blocks are neighbours in height when their spans come within `reach` of each other.
      const double top = -span[2 * q + 1] + reach, bottom = span[2 * q] - reach;
      Moments bin[9];  // by (sign di + 1) * 3 + (sign dj + 1); the block itself in bin 4
      cells.rows(b.i, b.j, r, [&](int dj, const int* cut) {
        const int sj = dj < 0 ? 0 : (dj == 0 ? 1 : 2);
        for (int seg = 0; seg < 3; ++seg) {
          if (cut[seg] == cut[seg + 1]) continue;
          Moments& acc = bin[seg * 3 + sj];
#if defined(TILTMAP_SSE2)
          // The sums in five registers (two moments each) instead of in memory.
          __m128d a0 = _mm_loadu_pd(acc.v), a1 = _mm_loadu_pd(acc.v + 2), a2 = _mm_loadu_pd(acc.v + 4),
                  a3 = _mm_loadu_pd(acc.v + 6), a4 = _mm_loadu_pd(acc.v + 8);
          // Without a branch: whether a block is near in height is a coin toss for the predictor.
          // lo <= top and -hi <= -bottom in one compare, the two lanes' answers and-ed across.
          const __m128d limit = _mm_set_pd(-bottom, top);
          for (int o = cut[seg]; o < cut[seg + 1]; ++o) {
            const __m128d both = _mm_cmple_pd(_mm_loadu_pd(span.data() + 2 * o), limit);
            const __m128d mask = _mm_and_pd(both, _mm_shuffle_pd(both, both, 1));
            const double* v = own[o].v;
            a0 = _mm_add_pd(a0, _mm_and_pd(mask, _mm_loadu_pd(v)));
            a1 = _mm_add_pd(a1, _mm_and_pd(mask, _mm_loadu_pd(v + 2)));
            a2 = _mm_add_pd(a2, _mm_and_pd(mask, _mm_loadu_pd(v + 4)));
            a3 = _mm_add_pd(a3, _mm_and_pd(mask, _mm_loadu_pd(v + 6)));
            a4 = _mm_add_pd(a4, _mm_and_pd(mask, _mm_loadu_pd(v + 8)));
          }
          _mm_storeu_pd(acc.v, a0);
          _mm_storeu_pd(acc.v + 2, a1);
          _mm_storeu_pd(acc.v + 4, a2);
          _mm_storeu_pd(acc.v + 6, a3);
          _mm_storeu_pd(acc.v + 8, a4);
#else
          for (int o = cut[seg]; o < cut[seg + 1]; ++o)
            if (span[2 * o] <= top && -span[2 * o + 1] >= bottom) acc.add(own[o]);
#endif
        }
      });
      Moments full;
      for (const Moments& x : bin) full.add(x);
      Cov best_cov{};
      double best_l = 0, best_flat = 1e9, l, flat;
      Cubic cubic;
      if (prepare_cubic(full, cubic) && solve_flatness(cubic, l, flat)) {
        best_cov = cubic.cov;
        best_l = l;
        best_flat = flat;
      }
      if (best_flat > kFlatEnough) {
        // Maybe an edge: the +i, -i, +j and -j halves of the neighbourhood, each with the block.
        // The flattest wins (on a tie, the first in this order).  They are solved in the order
        // of their flatness floors, so the winner usually comes first and the others are dropped
        // at their first iterate.
        static constexpr int kHalf[4][3] = {{6, 7, 8}, {0, 1, 2}, {2, 5, 8}, {0, 3, 6}};
        const double full_blocks = full.v[0] / points_per_block;
        Cubic halves[4];
        double floor_of[4];
        int order_of[4], count = 0;
        for (int h = 0; h < 4; ++h) {
          Moments half = own[q];
          for (int c : kHalf[h]) half.add(bin[c]);
          // A half must hold a fair share of the blocks to speak for the block.
          if (half.v[0] / points_per_block < std::max(4.0, 0.3 * full_blocks) - 1e-9) continue;
          if (!prepare_cubic(half, halves[h])) continue;
          floor_of[h] = halves[h].flatness_floor();
          int at = count++;  // insertion by floor, stable
          for (; at > 0 && floor_of[order_of[at - 1]] > floor_of[h]; --at) order_of[at] = order_of[at - 1];
          order_of[at] = h;
        }
        int best_half = 4;
        for (int o = 0; o < count; ++o) {
          const int h = order_of[o];
          // A half earlier in kHalf's order than the best half so far wins a tie with it.
          const bool wins_tie = best_half < 4 && h < best_half;
          if (!solve_flatness(halves[h], l, flat, wins_tie ? std::nextafter(best_flat, INFINITY) : best_flat)) continue;
          if (flat < best_flat || (wins_tie && flat == best_flat)) {
            best_cov = halves[h].cov;
            best_l = l;
            best_flat = flat;
            best_half = h;
          }
        }
      }
      if (best_flat > 1e8) continue;
      Eigen::Vector3d best = smallest_eigenvector(best_cov, best_l);
      if (!(best.squaredNorm() > 0.5) || !best.allFinite()) continue;
      // One sign convention for every normal (the tests compare them unoriented anyway).
      if (best.z() < 0 || (best.z() == 0 && (best.x() < 0 || (best.x() == 0 && best.y() < 0)))) best = -best;
      normals[k] = best;
    }
  }
  return normals;
}

}  // namespace tiltmap::planes
