// Normals per block by PCA over its neighbourhood (DESIGN §6; thesis §6.5 steps 1-3).
#include <cmath>

#include <Eigen/Eigenvalues>

#include "cell_index.h"
#include "plane_detector.h"

namespace tiltmap::planes {
namespace {

// First and second moments of a set of points (the upper triangle only): enough for a covariance.
struct Moments {
  double n = 0;  // points
  int blocks = 0;
  double s[3] = {0, 0, 0};
  double q[6] = {0, 0, 0, 0, 0, 0};  // xx, xy, xz, yy, yz, zz
  inline void add(const Moments& m) {
    n += m.n;
    blocks += m.blocks;
    for (int a = 0; a < 3; ++a) s[a] += m.s[a];
    for (int a = 0; a < 6; ++a) q[a] += m.q[a];
  }
  void add_point(const Eigen::Vector3d& p) {
    n += 1;
    for (int a = 0; a < 3; ++a) s[a] += p[a];
    q[0] += p.x() * p.x(); q[1] += p.x() * p.y(); q[2] += p.x() * p.z();
    q[3] += p.y() * p.y(); q[4] += p.y() * p.z(); q[5] += p.z() * p.z();
  }
};

// The points a block stands for: its mean, or the bottom, middle and top of a vertical span.
Moments block_moments(const Block& b) {
  Moments m;
  if (b.vertical) {
    m.add_point(Eigen::Vector3d(b.x, b.y, b.z - b.height));
    m.add_point(b.centre());
    m.add_point(Eigen::Vector3d(b.x, b.y, b.z));
  } else {
    m.add_point(b.centre());
  }
  m.blocks = 1;
  return m;
}

// Normal = eigenvector of the smallest eigenvalue; flatness = the smallest eigenvalue over the
// middle one (0 for a perfect plane; scale-free, so a wall's tall spans do not make it look flat).  Returns false for a degenerate set (a line or a point).
bool pca_normal(const Moments& m, Eigen::Vector3d& normal, double& flatness) {
  if (m.n < 3) return false;
  const Eigen::Vector3d mean(m.s[0] / m.n, m.s[1] / m.n, m.s[2] / m.n);
  Eigen::Matrix3d cov;
  cov(0, 0) = m.q[0] / m.n - mean.x() * mean.x();
  cov(0, 1) = cov(1, 0) = m.q[1] / m.n - mean.x() * mean.y();
  cov(0, 2) = cov(2, 0) = m.q[2] / m.n - mean.x() * mean.z();
  cov(1, 1) = m.q[3] / m.n - mean.y() * mean.y();
  cov(1, 2) = cov(2, 1) = m.q[4] / m.n - mean.y() * mean.z();
  cov(2, 2) = m.q[5] / m.n - mean.z() * mean.z();
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es;
  es.computeDirect(cov);
  const Eigen::Vector3d& ev = es.eigenvalues();  // ascending
  double trace = ev.sum();
  if (!(trace > 1e-12)) return false;
  // Collinear points (one vertical block, a row of patches) fix no plane.
  if (ev(1) < 1e-3 * trace) return false;
  normal = es.eigenvectors().col(0).normalized();
  flatness = std::max(0.0, ev(0)) / ev(1);
  return std::isfinite(flatness);
}

// Two blocks are neighbours in height when their spans come within `reach` of each other.
bool near_in_height(const Block& a, const Block& b, double reach) {
  double a_lo = a.z - a.height, b_lo = b.z - b.height;
  return b_lo <= a.z + reach && a_lo <= b.z + reach;
}

}  // namespace

std::vector<Eigen::Vector3d> block_normals(const std::vector<Block>& blocks, const PlaneOptions& opt) {
  const size_t n = blocks.size();
  std::vector<Eigen::Vector3d> normals(n, Eigen::Vector3d::Zero());
  if (n == 0) return normals;
  CellIndex index(blocks);
  std::vector<Moments> own(n);
  for (size_t k = 0; k < n; ++k) own[k] = block_moments(blocks[k]);
  const int r = std::max(0, opt.radius_cells);
  const double reach = r * opt.cell_size_m;
  // Below this flatness the full neighbourhood is trusted; above it the block may sit on an edge.
  constexpr double kFlatEnough = 0.05;
  struct Near {
    int block, di, dj;
  };
  std::vector<Near> near;
  for (size_t k = 0; k < n; ++k) {
    const Block& b = blocks[k];
    Moments full;
    full.add(own[k]);
    auto neighbour = [&](int other) {
      if (other == static_cast<int>(k)) return false;
      const Block& o = blocks[other];
      return o.vertical == b.vertical && near_in_height(b, o, reach);
    };
    near.clear();
    index.for_each_near(b.i, b.j, r, [&](int other, int di, int dj) {
      if (!neighbour(other)) return;
      full.add(own[other]);
      near.push_back({other, di, dj});
    });
    Eigen::Vector3d best;
    double best_flat = 1e9;
    Eigen::Vector3d cand;
    double flat;
    if (pca_normal(full, cand, flat)) { best = cand; best_flat = flat; }
    if (best_flat > kFlatEnough) {
      // Maybe an edge: the +i, -i, +j and -j halves of the neighbourhood, each with the block.
      Moments half[4];
      for (auto& h : half) h.add(own[k]);
      for (const Near& q : near) {
        if (q.di > 0) half[0].add(own[q.block]);
        if (q.di < 0) half[1].add(own[q.block]);
        if (q.dj > 0) half[2].add(own[q.block]);
        if (q.dj < 0) half[3].add(own[q.block]);
      }
      // A half must hold a fair share of the blocks to speak for the block.
      for (auto& h : half) {
        if (h.blocks < std::max(4.0, 0.3 * full.blocks)) continue;
        if (pca_normal(h, cand, flat) && flat < best_flat) { best = cand; best_flat = flat; }
      }
    }
    if (best_flat > 1e8) continue;
    // One sign convention for every normal (the tests compare them unoriented anyway).
    if (best.z() < 0 || (best.z() == 0 && (best.x() < 0 || (best.x() == 0 && best.y() < 0)))) best = -best;
    normals[k] = best;
  }
  return normals;
}

}  // namespace tiltmap::planes
