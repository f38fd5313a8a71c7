// The thesis' Efficient RANSAC on MLS blocks (docs/design.md §6; thesis §6.5 steps 1-6, §4.4.2).
#include "plane_detector.h"

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <random>
#include <unordered_set>

#include "cell_index.h"
#include "tiltmap/simd.h"

namespace tiltmap::planes {
namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) { return std::chrono::duration<double, std::milli>(Clock::now() - t0).count(); }

// A candidate plane and the blocks it scored (all still unassigned when it was scored).
struct Candidate {
  Eigen::Vector3d point, normal;
  bool vertical = false;
  int64_t count = 0;     // its score: inliers when it was drawn
  int64_t similar = 0;   // unassigned blocks of its kind with a normal within max_angle
  bool refined = false;  // its plane was refitted on its inliers and scored again (see below)
};

// The unassigned blocks of one kind, bucketed by normal for scoring (score only the
// blocks whose normal can be within max_angle).  A bucket is a cell of a K^3 grid over the unit
// normal; it keeps its axis b, the largest angle rho of its members' normals from b (lines:
// unoriented), and its members sorted by offset w = b.c.  For a candidate normal n at angle theta
// from b, the bucket is skipped when theta - rho > max_angle, counted whole for the similar
// blocks when theta + rho < max_angle, else tested block by block; and only the members whose
// offset can be within epsilon of the plane are tested for the distance (|n' - b| R bounds how
// far n'.c strays from b.c over the bucket, R its radius).  Margins keep the result equal to
// testing every block with the same float arithmetic.
class NormalIndex {
 public:
  static constexpr int kGrid = 16;

  void build(const std::vector<int>& members, const std::vector<Eigen::Vector3d>& centres,
             const std::vector<Eigen::Vector3d>& normals, double max_angle, size_t nblocks) {
    buckets_.clear();
    const size_t m = members.size();
    // (bucket key, block), by key then block: a counting sort over the K^3 keys.
    std::vector<std::pair<int, int>> keyed(m);
    {
      std::vector<int> key_of(m), start(kGrid * kGrid * kGrid + 1, 0);
      for (size_t q = 0; q < m; ++q) {
        const Eigen::Vector3d& nn = normals[members[q]];
        int key = 0;
        for (int a = 0; a < 3; ++a) key = key * kGrid + std::clamp(int((nn[a] + 1.0) * 0.5 * kGrid), 0, kGrid - 1);
        key_of[q] = key;
        ++start[size_t(key) + 1];
      }
      for (size_t c = 1; c < start.size(); ++c) start[c] += start[c - 1];
      for (size_t q = 0; q < m; ++q)
        keyed[size_t(start[size_t(key_of[q])]++)] = {key_of[q], members[q]};  // members ascend
    }
    cx_.resize(m);
    cy_.resize(m);
    cz_.resize(m);
    nx_.resize(m);
    ny_.resize(m);
    nz_.resize(m);
    w_.resize(m);
    block_.resize(m);
    alive_.assign(m, 1);
    pos_.assign(nblocks, -1);
    std::vector<std::pair<double, int>> run;
    for (size_t b0 = 0; b0 < m;) {
      size_t b1 = b0;
      while (b1 < m && keyed[b1].first == keyed[b0].first) ++b1;
      Bucket bk;
      Eigen::Vector3d axis = Eigen::Vector3d::Zero(), o = Eigen::Vector3d::Zero();
      for (size_t q = b0; q < b1; ++q) {
        axis += as_float(normals[keyed[q].second]);
        o += as_float(centres[keyed[q].second]);
      }
      axis.normalize();
      o /= double(b1 - b0);
      double min_cos = 1, radius = 0;
      run.clear();
      for (size_t q = b0; q < b1; ++q) {
        const Eigen::Vector3d c = as_float(centres[keyed[q].second]);
        min_cos = std::min(min_cos, std::fabs(axis.dot(as_float(normals[keyed[q].second]))));
        radius = std::max(radius, (c - o).norm());
        run.push_back({axis.dot(c), keyed[q].second});
      }
      std::sort(run.begin(), run.end());
      for (size_t q = b0; q < b1; ++q) {
        const int k = run[q - b0].second;
        const Eigen::Vector3f c = centres[k].cast<float>(), nn = normals[k].cast<float>();
        cx_[q] = c.x();
        cy_[q] = c.y();
        cz_[q] = c.z();
        nx_[q] = nn.x();
        ny_[q] = nn.y();
        nz_[q] = nn.z();
        w_[q] = run[q - b0].first;
        block_[q] = k;
        pos_[k] = int(q);
      }
      constexpr double kMargin = 1e-5;  // rad: far above the float arithmetic's error
      const double rho = std::acos(std::min(1.0, min_cos));
      bk.b = axis;
      bk.o = o;
      bk.radius = radius;
      bk.cos_out = max_angle + rho + kMargin >= M_PI / 2 ? -1.0 : std::cos(max_angle + rho + kMargin);
      bk.cos_in = max_angle - rho - kMargin <= 0 ? 2.0 : std::cos(max_angle - rho - kMargin);
      bk.begin = int(b0);
      bk.end = int(b1);
      bk.live = int(b1 - b0);
      buckets_.push_back(bk);
      b0 = b1;
    }
    bucket_of_.assign(m, 0);
    for (size_t b = 0; b < buckets_.size(); ++b)
      for (int q = buckets_[b].begin; q < buckets_[b].end; ++q) bucket_of_[q] = int(b);
  }

  // The block leaves the pool (no-op when it is not in this index or already gone).
  void remove(int k) {
    if (k < 0 || size_t(k) >= pos_.size() || pos_[k] < 0) return;
    const int q = pos_[k];
    if (!alive_[q]) return;
    alive_[q] = 0;
    --buckets_[bucket_of_[q]].live;
  }

  // Blocks within eps of the plane whose normal is within max_angle of its normal (unoriented),
  // sorted when `inliers` is given; `similar` = blocks whose normal is within max_angle.
  void score(const Eigen::Vector3d& p, const Eigen::Vector3d& n, double eps, double cos_max, std::vector<int>* inliers,
             int64_t& count, int64_t& similar) const {
    if (inliers) inliers->clear();
    int64_t n_similar = 0, n_count = 0;
    const float px = float(p.x()), py = float(p.y()), pz = float(p.z());
    const float qx = float(n.x()), qy = float(n.y()), qz = float(n.z());
    const float e = float(eps), c = float(cos_max);
    const Eigen::Vector3d nq(qx, qy, qz), pq(px, py, pz);
    for (const Bucket& bk : buckets_) {
      if (bk.live == 0) continue;
      const double dot = nq.dot(bk.b);
      const double cb = std::fabs(dot);
      if (cb < bk.cos_out) continue;      // every member's normal is too far
      const bool whole = cb > bk.cos_in;  // every member's normal is near enough
      if (whole) n_similar += bk.live;
      int q0 = bk.begin, q1 = bk.end;
      if (whole) {
        // Only the members whose offset along b can put them within eps of the plane.
        const Eigen::Vector3d n1 = dot < 0 ? Eigen::Vector3d(-nq) : nq;
        const Eigen::Vector3d d = n1 - bk.b;
        const double target = n1.dot(pq) - d.dot(bk.o);
        const double slack = eps + d.norm() * bk.radius + 1e-4;
        q0 = int(std::lower_bound(w_.begin() + bk.begin, w_.begin() + bk.end, target - slack) - w_.begin());
        q1 = int(std::upper_bound(w_.begin() + q0, w_.begin() + bk.end, target + slack) - w_.begin());
      }
      if (inliers) {
        for (int q = q0; q < q1; ++q) {
          if (!alive_[q]) continue;
          const float nd = std::fabs(qx * nx_[q] + qy * ny_[q] + qz * nz_[q]);
          if (nd < c) continue;
          if (!whole) ++n_similar;
          const float dist = std::fabs(qx * (cx_[q] - px) + qy * (cy_[q] - py) + qz * (cz_[q] - pz));
          if (dist <= e) {
            ++n_count;
            inliers->push_back(block_[size_t(q)]);
          }
        }
        continue;
      }
      // Counting only: no branches (the tests' outcomes are unpredictable), so it vectorises.
      const float *cx = cx_.data(), *cy = cy_.data(), *cz = cz_.data(), *nx = nx_.data(), *ny = ny_.data(),
                  *nz = nz_.data();
      const uint8_t* alive = alive_.data();
      int32_t sim = 0, cnt = 0;
      int q = q0;
#if defined(TILTMAP_SSE2)
      // Four blocks at a time, the same float operations in the same order as below.
      {
        const __m128 vqx = _mm_set1_ps(qx), vqy = _mm_set1_ps(qy), vqz = _mm_set1_ps(qz);
        const __m128 vpx = _mm_set1_ps(px), vpy = _mm_set1_ps(py), vpz = _mm_set1_ps(pz);
        const __m128 vc = _mm_set1_ps(c), ve = _mm_set1_ps(e);
        const __m128 abs_mask = _mm_castsi128_ps(_mm_set1_epi32(0x7fffffff));
        const __m128i zero = _mm_setzero_si128();
        for (; q + 4 <= q1; q += 4) {
          __m128 nd =
              _mm_add_ps(_mm_add_ps(_mm_mul_ps(vqx, _mm_loadu_ps(nx + q)), _mm_mul_ps(vqy, _mm_loadu_ps(ny + q))),
                         _mm_mul_ps(vqz, _mm_loadu_ps(nz + q)));
          nd = _mm_and_ps(nd, abs_mask);
          __m128 dist = _mm_add_ps(_mm_add_ps(_mm_mul_ps(vqx, _mm_sub_ps(_mm_loadu_ps(cx + q), vpx)),
                                              _mm_mul_ps(vqy, _mm_sub_ps(_mm_loadu_ps(cy + q), vpy))),
                                   _mm_mul_ps(vqz, _mm_sub_ps(_mm_loadu_ps(cz + q), vpz)));
          dist = _mm_and_ps(dist, abs_mask);
          int32_t a4;
          std::memcpy(&a4, alive + q, 4);
          __m128i a = _mm_unpacklo_epi16(_mm_unpacklo_epi8(_mm_cvtsi32_si128(a4), zero), zero);
          const __m128 ok = _mm_and_ps(_mm_castsi128_ps(_mm_cmpgt_epi32(a, zero)), _mm_cmpge_ps(nd, vc));
          static constexpr int8_t kBits[16] = {0, 1, 1, 2, 1, 2, 2, 3,
                                               1, 2, 2, 3, 2, 3, 3, 4};  // no popcnt in x86-64 v1
          sim += kBits[_mm_movemask_ps(ok)];
          cnt += kBits[_mm_movemask_ps(_mm_and_ps(ok, _mm_cmple_ps(dist, ve)))];
        }
      }
#endif
      for (; q < q1; ++q) {
        const float nd = std::fabs(qx * nx[q] + qy * ny[q] + qz * nz[q]);
        const float dist = std::fabs(qx * (cx[q] - px) + qy * (cy[q] - py) + qz * (cz[q] - pz));
        const int32_t ok = int32_t(alive[q]) & int32_t(nd >= c);
        sim += ok;
        cnt += ok & int32_t(dist <= e);
      }
      if (!whole) n_similar += sim;
      n_count += cnt;
    }
    similar = n_similar;
    count = n_count;
    if (inliers) {
      // In block order: a sort for a few, a sweep over the flags of all blocks for many.
      if (inliers->size() * 32 < pos_.size()) {
        std::sort(inliers->begin(), inliers->end());
      } else {
        flag_.assign(pos_.size(), 0);
        for (int k : *inliers) flag_[size_t(k)] = 1;
        inliers->clear();
        for (size_t k = 0; k < flag_.size(); ++k)
          if (flag_[k]) inliers->push_back(int(k));
      }
    }
  }

 private:
  static Eigen::Vector3d as_float(const Eigen::Vector3d& v) { return v.cast<float>().cast<double>(); }
  struct Bucket {
    Eigen::Vector3d b, o;
    double radius = 0, cos_out = -1, cos_in = 2;
    int begin = 0, end = 0, live = 0;
  };
  std::vector<Bucket> buckets_;
  std::vector<float> cx_, cy_, cz_, nx_, ny_, nz_;
  std::vector<double> w_;
  std::vector<int> block_, pos_, bucket_of_;
  std::vector<uint8_t> alive_;
  mutable std::vector<uint8_t> flag_;  // scratch for putting inliers in block order
};

// The k-th smallest of v (what nth_element leaves at k), v left as it is: a histogram pass finds
// the bin that holds rank k (bins are monotone in the value), nth_element runs on that bin alone.
double kth_smallest(const std::vector<double>& v, size_t k) {
  thread_local std::vector<double> scratch;
  if (v.size() < 128) {
    scratch.assign(v.begin(), v.end());
    std::nth_element(scratch.begin(), scratch.begin() + long(k), scratch.end());
    return scratch[k];
  }
  const auto [mn, mx] = std::minmax_element(v.begin(), v.end());
  const double lo = *mn, hi = *mx;
  if (!(hi > lo)) return lo;
  constexpr int kBins = 512;
  const double scale = kBins / (hi - lo);
  auto bin = [&](double x) { return std::min(kBins - 1, int((x - lo) * scale)); };
  int count[kBins] = {};
  for (double x : v) ++count[bin(x)];
  size_t below = 0;
  int b = 0;
  while (below + size_t(count[b]) <= k) below += size_t(count[b++]);
  scratch.clear();
  for (double x : v)
    if (bin(x) == b) scratch.push_back(x);
  std::nth_element(scratch.begin(), scratch.begin() + long(k - below), scratch.end());
  return scratch[k - below];
}

// Least-squares plane through the blocks' points (vertical blocks: bottom, middle, top).
bool fit_plane(const std::vector<Block>& blocks, const std::vector<int>& members, Eigen::Vector3d& point,
               Eigen::Vector3d& normal) {
  double sx = 0, sy = 0, sz = 0, xx = 0, xy = 0, xz = 0, yy = 0, yz = 0, zz = 0, n = 0;
  auto add = [&](double x, double y, double z) {
    sx += x;
    sy += y;
    sz += z;
    xx += x * x;
    xy += x * y;
    xz += x * z;
    yy += y * y;
    yz += y * z;
    zz += z * z;
    n += 1;
  };
  for (int k : members) {
    const Block& b = blocks[k];
    const Eigen::Vector3d c = b.centre();
    if (b.vertical) {
      add(b.x, b.y, double(b.z - b.height));
      add(c.x(), c.y(), c.z());
      add(b.x, b.y, b.z);
    } else {
      add(c.x(), c.y(), c.z());
    }
  }
  // clang-format off: the covariance row by row
  if (n < 3) return false;
  const Eigen::Vector3d mean(sx / n, sy / n, sz / n);
  Eigen::Matrix3d cov;
  cov << xx / n - mean.x() * mean.x(), xy / n - mean.x() * mean.y(), xz / n - mean.x() * mean.z(),
         xy / n - mean.y() * mean.x(), yy / n - mean.y() * mean.y(), yz / n - mean.y() * mean.z(),
         xz / n - mean.z() * mean.x(), yz / n - mean.z() * mean.y(), zz / n - mean.z() * mean.z();
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es(cov);
  if (es.info() != Eigen::Success) return false;
  Eigen::Vector3d nn = es.eigenvectors().col(0).normalized();
  // clang-format on
  if (!nn.allFinite()) return false;
  if (nn.dot(normal) < 0) nn = -nn;
  // The barycentre of the block centres is the plane's point (plane_t.point).
  Eigen::Vector3d c = Eigen::Vector3d::Zero();
  for (int k : members) c += blocks[k].centre();
  c /= double(members.size());
  point = c - nn * nn.dot(c - mean);
  normal = nn;
  return true;
}

// The least-squares fit again on its core: blocks whose residual is within 2.5 robust sigmas
// (MAD).  Edge blocks that mix a surface with its side (a table top's rim) then do not tilt it.
// A horizontal surface is fitted on its interior (patches whose four neighbour cells hold
// patches of the same plane) when it has one: the MLS blends a rim's side hits into its patches.
void refit_trimmed(const std::vector<Block>& blocks, const std::vector<Eigen::Vector3d>& normals,
                   const std::vector<int>& all, Eigen::Vector3d& point, Eigen::Vector3d& normal, CellSet& cells) {
  std::vector<int> members = all;
  if (!blocks.empty() && !all.empty() && std::fabs(normal.z()) > 0.7) {
    cells.clear();
    for (int k : all) cells.insert(blocks[k].i, blocks[k].j);
    std::vector<int> interior;
    for (int k : all) {
      const Block& b = blocks[k];
      if (cells.contains(int64_t(b.i) + 1, b.j) && cells.contains(int64_t(b.i) - 1, b.j) &&
          cells.contains(b.i, int64_t(b.j) + 1) && cells.contains(b.i, int64_t(b.j) - 1))
        interior.push_back(k);
    }
    cells.clear();
    if (interior.size() >= std::max<size_t>(10, all.size() / 3)) members = interior;
  }
  if (!fit_plane(blocks, members, point, normal)) return;
  double spread = 0;  // robust sigma of the members' offsets along the median normal
  // The core: members whose own normal is within 2 deg of the members' median normal and that lie
  // on the median plane of that normal.  More than half of a surface's blocks are interior blocks
  // with good normals, so the rim (blocks that blend a surface with its side) cannot move it.
  {
    std::vector<double> comp[3];
    for (auto& v : comp) v.reserve(members.size());
    for (int k : members) {
      Eigen::Vector3d n = normals[k].dot(normal) < 0 ? Eigen::Vector3d(-normals[k]) : normals[k];
      for (int a = 0; a < 3; ++a) comp[a].push_back(n[a]);
    }
    auto median_of = [](std::vector<double>& v) { return kth_smallest(v, v.size() / 2); };
    Eigen::Vector3d nm(median_of(comp[0]), median_of(comp[1]), median_of(comp[2]));
    if (nm.norm() > 0.5) {
      nm.normalize();
      const double cos2 = std::cos(2.0 * 3.14159265358979323846 / 180.0);
      std::vector<double> offsets;
      for (int k : members) offsets.push_back(nm.dot(blocks[k].centre()));
      std::vector<double> tmp = offsets;
      const double off = median_of(tmp);
      std::vector<double> dev;
      for (double o : offsets) dev.push_back(std::fabs(o - off));
      tmp = dev;
      spread = 1.4826 * median_of(tmp);
      const double band = std::max(0.004, 2.5 * spread);
      std::vector<int> core;
      for (size_t q = 0; q < members.size(); ++q)
        if (dev[q] <= band && std::fabs(normals[members[q]].dot(nm)) >= cos2) core.push_back(members[q]);
      Eigen::Vector3d p = point, n = nm;
      if (core.size() >= std::max<size_t>(10, members.size() / 4) && fit_plane(blocks, core, p, n)) {
        point = p;
        normal = n;
        members.clear();  // done: skip the consensus below
      }
    }
  }
  if (members.empty()) {
    Eigen::Vector3d c = Eigen::Vector3d::Zero();
    for (int k : all) c += blocks[k].centre();
    c /= double(all.size());
    point = c - normal * normal.dot(c - point);
    return;
  }
  // Tight consensus: of a few planes through three members (and the least-squares one), the one
  // with most members within `tight`; the least-squares fit on those.  A third of biased rim blocks
  // cannot tilt it, as they do a plain least-squares fit.  `tight` is 4 mm, or the members' robust
  // sigma when larger: a noisy map's wall is a slab a dozen cm thick, and a 4 mm slice of it is
  // any of its layers (a wall 6 cm off, or tilted 1.7 deg, on the noisy office).
  const double tight = std::max(0.004, spread);
  std::vector<Eigen::Vector3d> centre_of(members.size());
  std::vector<double> cx(members.size()), cy(members.size()), cz(members.size());
  for (size_t q = 0; q < members.size(); ++q) {
    centre_of[q] = blocks[members[q]].centre();
    cx[q] = centre_of[q].x();
    cy[q] = centre_of[q].y();
    cz[q] = centre_of[q].z();
  }
  auto within = [&](const Eigen::Vector3d& p, const Eigen::Vector3d& n, std::vector<int>* out) {
    int count = 0;
    if (!out) {  // counting only: columns, no branch
      const double nx = n.x(), ny = n.y(), nz = n.z(), px = p.x(), py = p.y(), pz = p.z();
      for (size_t q = 0; q < members.size(); ++q)
        count += std::fabs(nx * (cx[q] - px) + ny * (cy[q] - py) + nz * (cz[q] - pz)) <= tight;
      return count;
    }
    for (size_t q = 0; q < members.size(); ++q)
      if (std::fabs(n.dot(centre_of[q] - p)) <= tight) {
        ++count;
        out->push_back(members[q]);
      }
    return count;
  };
  Eigen::Vector3d best_p = point, best_n = normal;
  int best = within(point, normal, nullptr);
  std::mt19937_64 rng(members.size());
  for (int trial = 0; trial < 48 && members.size() >= 3; ++trial) {
    const Eigen::Vector3d a = blocks[members[rng() % members.size()]].centre();
    const Eigen::Vector3d b = blocks[members[rng() % members.size()]].centre();
    const Eigen::Vector3d c = blocks[members[rng() % members.size()]].centre();
    Eigen::Vector3d n = (b - a).cross(c - a);
    if (n.norm() < 1e-6) continue;
    n.normalize();
    if (std::fabs(n.dot(normal)) < 0.98) continue;  // far from the surface's attitude
    if (n.dot(normal) < 0) n = -n;
    int count = within(a, n, nullptr);
    if (count > best) {
      best = count;
      best_p = a;
      best_n = n;
    }
  }
  std::vector<int> core;
  within(best_p, best_n, &core);
  Eigen::Vector3d p = best_p, n = best_n;
  if (core.size() >= 3 && fit_plane(blocks, core, p, n)) {
    point = p;
    normal = n;
  }
  // The plane's point is the barycentre of all its inliers, projected on the refit plane.
  Eigen::Vector3d c = Eigen::Vector3d::Zero();
  for (int k : all) c += blocks[k].centre();
  c /= double(all.size());
  point = c - normal * normal.dot(c - point);
}

// The largest group of inliers connected through cells at most `gap` cells apart.
std::vector<int> largest_component(const std::vector<Block>& blocks, const std::vector<int>& members, int gap) {
  std::vector<Block> sub;
  sub.reserve(members.size());
  for (int k : members) sub.push_back(blocks[k]);
  CellIndex index(sub);
  std::vector<int> comp(sub.size(), -1), best;
  int ncomp = 0;
  std::vector<int> stack, current;
  for (size_t s = 0; s < sub.size(); ++s) {
    if (comp[s] >= 0) continue;
    current.clear();
    stack.assign(1, int(s));
    comp[s] = ncomp;
    while (!stack.empty()) {
      int a = stack.back();
      stack.pop_back();
      current.push_back(a);
      index.for_each_near(sub[a].i, sub[a].j, gap, [&](int b, int, int) {
        if (comp[b] < 0) {
          comp[b] = ncomp;
          stack.push_back(b);
        }
      });
    }
    ++ncomp;
    if (current.size() > best.size()) best = current;
  }
  std::vector<int> out;
  out.reserve(best.size());
  for (int a : best) out.push_back(members[a]);
  std::sort(out.begin(), out.end());
  return out;
}

void fill_extent(const std::vector<Block>& blocks, Plane& plane) {
  const Eigen::Vector3d& n = plane.normal;
  Eigen::Vector3d u;
  if (std::fabs(n.z()) > 0.9) {
    u = Eigen::Vector3d::UnitX() - n * n.x();
  } else {
    u = Eigen::Vector3d::UnitZ().cross(n);
  }
  u.normalize();
  Eigen::Vector3d v = n.cross(u).normalized();
  plane.axis_u = u;
  plane.axis_v = v;
  double min_u = 1e300, max_u = -1e300, min_v = 1e300, max_v = -1e300;
  double sq = 0;
  for (int k : plane.inliers) {
    const Block& b = blocks[k];
    Eigen::Vector3d pts[2] = {{b.x, b.y, b.z - b.height}, {b.x, b.y, b.z}};
    for (const auto& p : pts) {
      Eigen::Vector3d d = p - plane.point;
      min_u = std::min(min_u, d.dot(u));
      max_u = std::max(max_u, d.dot(u));
      min_v = std::min(min_v, d.dot(v));
      max_v = std::max(max_v, d.dot(v));
    }
    double dist = n.dot(b.centre() - plane.point);
    sq += dist * dist;
  }
  plane.min_u = min_u;
  plane.max_u = max_u;
  plane.min_v = min_v;
  plane.max_v = max_v;
  plane.rms_m = plane.inliers.empty() ? 0 : std::sqrt(sq / double(plane.inliers.size()));
}

bool valid_block(const Block& b) {
  return std::isfinite(b.x) && std::isfinite(b.y) && std::isfinite(b.z) && std::isfinite(b.height) && b.height >= 0;
}

}  // namespace

const char* label_name(Label label) {
  switch (label) {
    case Label::kFloor:
      return "floor";
    case Label::kCeiling:
      return "ceiling";
    case Label::kWall:
      return "wall";
    case Label::kTable:
      return "table";
    case Label::kRamp:
      return "ramp";
    default:
      return "other";
  }
}

double candidates_needed(double n, double N, double p) {
  if (N <= 0 || n <= 0) return INFINITY;
  double pn = std::pow(std::min(1.0, n / N), 3.0);
  if (pn >= 1.0) return 1.0;
  return std::log(1.0 - p) / std::log1p(-pn);
}

// P(n, s) = 1 - (1 - (n/N)^3)^s: the probability that s candidates would have found a plane of n
// blocks among N (thesis §4.4.2).
static double found_probability(double n, double N, double s) {
  if (N <= 0) return 1.0;
  double pn = std::pow(std::min(1.0, n / N), 3.0);
  if (pn >= 1.0) return 1.0;
  return 1.0 - std::exp(s * std::log1p(-pn));
}

PlaneResult detect_planes(const std::vector<Block>& blocks, const PlaneOptions& opt) {
  auto t0 = Clock::now();
  std::vector<Eigen::Vector3d> normals = block_normals(blocks, opt);
  double normals_ms = ms_since(t0);
  PlaneResult r = detect_planes_with_normals(blocks, normals, opt);
  r.normals_ms = normals_ms;
  return r;
}

PlaneResult detect_planes_with_normals(const std::vector<Block>& blocks, const std::vector<Eigen::Vector3d>& normals,
                                       const PlaneOptions& opt) {
  auto t0 = Clock::now();
  PlaneResult result;
  result.normals = normals;
  const int n = int(blocks.size());
  const double cos_max = std::cos(opt.max_angle_rad);
  const double eps = opt.epsilon_m;
  const int r = std::max(1, opt.radius_cells);
  const double reach = r * opt.cell_size_m;
  const int tau = std::max(3, opt.min_inliers);
  std::mt19937_64 rng(opt.seed);
  auto uniform = [&](size_t m) { return size_t(rng() % m); };  // same on every platform

  std::vector<char> assigned(n, 0);
  std::vector<char> usable(n, 0);  // finite, with a normal
  for (int k = 0; k < n; ++k) usable[k] = valid_block(blocks[k]) && normals[k].squaredNorm() > 0.5;
  std::vector<Eigen::Vector3d> centres(n);
  for (int k = 0; k < n; ++k) centres[k] = blocks[k].centre();
  CellSet cell_set(blocks);  // scratch for refit_trimmed and the merge
  // The usable blocks of each kind by cell, for drawing a candidate's second and third blocks (the
  // same order as a walk over the cells, so the same blocks are drawn).
  struct DrawGrid {
    KindGrid cells;
    std::vector<int> block;
    std::vector<double> lo, hi;  // the spans' floats, widened
    std::vector<Eigen::Vector3d> normal;
  };
  DrawGrid draw_grid[2] = {{KindGrid(blocks, [&](int k) { return usable[k] && !blocks[k].vertical; }), {}, {}, {}, {}},
                           {KindGrid(blocks, [&](int k) { return usable[k] && blocks[k].vertical; }), {}, {}, {}, {}}};
  for (DrawGrid& g : draw_grid) {
    g.block = g.cells.order();
    for (int k : g.block) {
      g.lo.push_back(double(blocks[k].z - blocks[k].height));
      g.hi.push_back(double(blocks[k].z));
      g.normal.push_back(normals[k]);
    }
  }

  NormalIndex pools[2];  // the unassigned usable blocks: [0] horizontal patches, [1] vertical blocks
  {
    std::vector<int> kind[2];
    for (int k = 0; k < n; ++k)
      if (usable[k]) kind[blocks[k].vertical ? 1 : 0].push_back(k);
    for (int v = 0; v < 2; ++v) pools[v].build(kind[v], centres, normals, opt.max_angle_rad, size_t(n));
  }
  std::vector<int> open;  // unassigned usable blocks (ascending), for drawing the first block
  for (int k = 0; k < n; ++k)
    if (usable[k]) open.push_back(k);
  // Blocks assigned since the last rebuild leave `open` (keeping its order) and the pools.
  auto rebuild = [&]() {
    size_t kept = 0;
    for (int k : open) {
      if (assigned[k]) {
        pools[blocks[k].vertical ? 1 : 0].remove(k);
        continue;
      }
      open[kept++] = k;
    }
    open.resize(kept);
  };
  // Blocks found with fewer than two candidate neighbours: they never get more (blocks only
  // leave), so drawing one again needs no new look.
  std::vector<char> lonely(size_t(n), 0);

  // The tilt axis; the scan centre turns around it 0.11 m away (DESIGN §4).
  auto passes_sensor = [&](const Eigen::Vector3d& point, const Eigen::Vector3d& normal) {
    if (!std::isfinite(opt.sensor_x_m) || !std::isfinite(opt.sensor_y_m)) return false;
    Eigen::Vector3d sensor(opt.sensor_x_m, opt.sensor_y_m, opt.sensor_height_m);
    return std::fabs(normal.dot(sensor - point)) < opt.fan_distance_m;
  };
  auto through_sensor = [&](const Plane& p) { return passes_sensor(p.point, p.normal); };
  std::vector<Candidate> live;
  std::vector<int> near;
  int64_t fruitless_draws = 0;
  // Draws one candidate (thesis §6.5 steps 1-4); false when the drawn block has too few neighbours.
  auto draw = [&]() -> bool {
    ++result.draws;
    int b0 = open[uniform(open.size())];
    if (lonely[size_t(b0)]) return false;
    const Block& a = blocks[b0];
    const Eigen::Vector3d& n0 = normals[b0];
    near.clear();
    const DrawGrid& g = draw_grid[a.vertical ? 1 : 0];
    const double a_top = double(a.z) + reach;
    const float a_lo = a.z - a.height;
    const double a_lo_d = double(a_lo);
    size_t count = 0;
    g.cells.rows(a.i, a.j, r, [&](int, const int* cut) {
      // Every block is written, the count moves on only for a neighbour: no branch to mispredict.
      near.resize(count + size_t(cut[3] - cut[0]));
      int* out = near.data();
      for (int q = cut[0]; q < cut[3]; ++q) {
        const int o = g.block[size_t(q)];
        const bool ok = (o != b0) & (assigned[o] == 0) & (g.lo[size_t(q)] <= a_top) &
                        (a_lo_d <= g.hi[size_t(q)] + reach) & (std::fabs(g.normal[size_t(q)].dot(n0)) >= cos_max);
        out[count] = o;
        count += ok;
      }
    });
    near.resize(count);
    if (near.size() < 2) {
      lonely[size_t(b0)] = 1;
      return false;
    }
    size_t s1 = uniform(near.size());
    size_t s2 = uniform(near.size() - 1);
    if (s2 >= s1) ++s2;
    int b1 = near[s1], b2 = near[s2];
    Candidate c;
    c.vertical = a.vertical;
    c.point = (centres[b0] + centres[b1] + centres[b2]) / 3.0;
    // The mean of the three normals (the thesis' change to eRANSAC), signs aligned with the first.
    Eigen::Vector3d n1 = normals[b1].dot(n0) < 0 ? -normals[b1] : normals[b1];
    Eigen::Vector3d n2 = normals[b2].dot(n0) < 0 ? -normals[b2] : normals[b2];
    c.normal = (n0 + n1 + n2).normalized();
    for (int b : {b0, b1, b2})
      if (std::fabs(c.normal.dot(centres[b] - c.point)) > eps) return false;  // not one plane
    // Through the sensor: a scan line's fan, or the streaks range noise draws along the beams
    // (the blocks of a far, grazed surface: the corridor's landing).  Never a surface; refused
    // before it can win and retire the surface's blocks with it.
    if (passes_sensor(c.point, c.normal)) {
      ++result.fan_candidates;
      return false;
    }
    pools[c.vertical ? 1 : 0].score(c.point, c.normal, eps, cos_max, nullptr, c.count, c.similar);
    ++result.candidates;
    live.push_back(std::move(c));
    return true;
  };

  while (int(open.size()) >= tau && result.candidates < opt.max_candidates) {
    // Draw a batch of candidates (the thesis' t per round).
    int made = 0;
    for (int attempt = 0; made < opt.batch && attempt < 20 * opt.batch; ++attempt) {
      if (draw()) {
        ++made;
        fruitless_draws = 0;
      } else {
        ++fruitless_draws;
      }
    }
    if (made == 0 && fruitless_draws > 2000) break;  // nothing left that can make a plane
    if (live.empty()) continue;
    auto best_of = [&]() {
      size_t b = 0;
      for (size_t c = 1; c < live.size(); ++c)
        if (live[c].count > live[b].count || (live[c].count == live[b].count && live[c].similar < live[b].similar))
          b = c;
      return b;
    };
    size_t best = best_of();
    // Local optimisation (Chum, Matas & Kittler 2003, LO-RANSAC): the round's best candidate is
    // refitted by least squares on its inliers and scored again, once.  Three blocks' normals fix
    // a plane only as well as those normals are: on a sparse, noisy surface (a landing 5 m away,
    // one hit per patch) they lean a few degrees, the tilted slab holds fewer than tau blocks and
    // the surface would never be accepted; its refit holds them all.
    while (!live[best].refined && 2 * live[best].count >= tau) {
      Candidate& c = live[best];
      c.refined = true;
      Eigen::Vector3d p = c.point, nn = c.normal;
      pools[c.vertical ? 1 : 0].score(c.point, c.normal, eps, cos_max, &near, c.count, c.similar);
      if (fit_plane(blocks, near, p, nn)) {
        int64_t count = 0, similar = 0;
        pools[c.vertical ? 1 : 0].score(p, nn, eps, cos_max, nullptr, count, similar);
        if (count > c.count && !passes_sensor(p, nn)) {
          c.point = p;
          c.normal = nn;
          c.count = count;
          c.similar = similar;
        }
      }
      best = best_of();
    }
    const double s = double(live.size());
    const double all = double(open.size());
    double n_ref = opt.similar_normal_test ? double(live[best].similar) : all;
    double score_best = double(live[best].count);
    if (score_best < tau) {
      // Termination: no plane of tau blocks can have been missed (P(tau, s) > probability).
      double n_term = all;
      if (opt.similar_normal_test) {
        n_term = 0;
        for (const Candidate& c : live) n_term = std::max(n_term, double(c.similar));
      }
      if (found_probability(tau, n_term, s) >= opt.probability) break;
      continue;
    }
    if (found_probability(score_best, n_ref, s) < opt.probability) continue;

    // Accept: least-squares refit, inliers collected again around the refit plane, twice.
    Candidate c = std::move(live[best]);
    live.erase(live.begin() + long(best));
    Plane plane;
    plane.vertical_blocks = c.vertical;
    plane.normal = c.normal;
    plane.point = c.point;
    std::vector<int> members;
    int64_t count = 0, similar = 0;
    pools[c.vertical ? 1 : 0].score(c.point, c.normal, eps, cos_max, &members, count, similar);
    for (int pass = 0; pass < 2; ++pass) {
      Eigen::Vector3d p = plane.point, nn = plane.normal;
      if (!fit_plane(blocks, members, p, nn)) break;
      std::vector<int> again;
      pools[c.vertical ? 1 : 0].score(p, nn, eps, cos_max, &again, count, similar);
      if (int(again.size()) < tau) break;
      plane.point = p;
      plane.normal = nn;
      members.swap(again);
    }
    if (through_sensor(plane)) {
      // The fan of a scan line, not a surface: its blocks retire (left over, never drawn again).
      // Only those whose own normal is the fan's (within max_angle / 2): a fan's slab also
      // crosses the surfaces it was drawn through (the corridor's stairs, whose nosings line up
      // with the sensor, and the landing below them), and their blocks are not the fan's.  When
      // that leaves most of the fan in the pool, all of it goes, or it would be drawn again.
      ++result.fans_refused;
      const double cos_fan = std::cos(0.5 * opt.max_angle_rad);
      size_t retired = 0;
      for (int k : members) retired += std::fabs(normals[k].dot(plane.normal)) >= cos_fan;
      const bool all_of_it = 2 * retired < members.size();
      for (int k : members)
        if (all_of_it || std::fabs(normals[k].dot(plane.normal)) >= cos_fan) assigned[k] = 2;
      live.clear();
      rebuild();
      continue;
    }
    if (opt.split_components) members = largest_component(blocks, members, r);
    if (int(members.size()) < tau) continue;  // a candidate that falls apart is not a plane
    refit_trimmed(blocks, normals, members, plane.point, plane.normal, cell_set);
    std::sort(members.begin(), members.end());
    plane.inliers = members;
    for (int k : members) assigned[k] = 1;
    plane.id = int(result.planes.size());
    result.planes.push_back(std::move(plane));
    // Candidates that shared blocks with the accepted plane are gone (eRANSAC).
    // The others lose the accepted blocks from their similar-normal count.
    const std::vector<int>& taken = result.planes.back().inliers;
    // Quick tests first: the cone of the taken blocks' normals (a candidate whose normal is
    // farther than max_angle from all of them neither shares a block nor loses a similar one) and
    // the box of their centres (a candidate whose slab misses it shares no block).
    const Eigen::Vector3d axis = result.planes.back().normal;
    double cone_cos = 1;
    Eigen::Vector3d box_lo = Eigen::Vector3d::Constant(INFINITY), box_hi = -box_lo;
    for (int k : taken) {
      cone_cos = std::min(cone_cos, std::fabs(axis.dot(normals[k])));
      box_lo = box_lo.cwiseMin(centres[k]);
      box_hi = box_hi.cwiseMax(centres[k]);
    }
    const double reach_angle = opt.max_angle_rad + std::acos(std::min(1.0, cone_cos)) + 1e-6;
    const double cos_reach = reach_angle >= M_PI / 2 ? -1.0 : std::cos(reach_angle);
    const Eigen::Vector3d box_mid = 0.5 * (box_lo + box_hi), box_half = 0.5 * (box_hi - box_lo);
    live.erase(std::remove_if(live.begin(), live.end(),
                              [&](Candidate& o) {
                                if (o.vertical != result.planes.back().vertical_blocks) return false;
                                if (std::fabs(o.normal.dot(axis)) < cos_reach) return false;
                                const bool may_share = std::fabs(o.normal.dot(box_mid - o.point)) <=
                                                       eps + 1e-9 + o.normal.cwiseAbs().dot(box_half);
                                int64_t similar_taken = 0;
                                if (!may_share) {
                                  for (int k : taken) similar_taken += std::fabs(o.normal.dot(normals[k])) >= cos_max;
                                  o.similar -= similar_taken;
                                  return false;
                                }
                                for (int k : taken) {
                                  if (std::fabs(o.normal.dot(normals[k])) < cos_max) continue;
                                  if (std::fabs(o.normal.dot(centres[k] - o.point)) <= eps) return true;
                                  ++similar_taken;
                                }
                                o.similar -= similar_taken;
                                return false;
                              }),
               live.end());
    rebuild();
  }

  // One surface can come out twice: once from vertical blocks and once from patches (a far wall
  // whose sparse scan lines left single-hit patches on it), or as parallel layers a few cm apart
  // (a noisy map spreads a far wall's hits over the cells in front of and behind it).  Coplanar
  // planes become one; so do parallel ones within merge_distance whose blocks lie side by side.
  const double cos_merge = std::cos(opt.max_angle_rad / 3);
  auto side_by_side = [&](const Plane& a, const Plane& b) {
    cell_set.clear();
    for (int k : a.inliers) cell_set.insert(blocks[k].i, blocks[k].j);
    size_t near_count = 0;
    for (int k : b.inliers) {
      bool hit = false;
      for (int dj = -2; dj <= 2 && !hit; ++dj)
        for (int di = -2; di <= 2 && !hit; ++di)
          hit = cell_set.contains(int64_t(blocks[k].i) + di, int64_t(blocks[k].j) + dj);
      near_count += hit;
    }
    cell_set.clear();
    return near_count * 2 >= b.inliers.size();
  };
  // A merged plane gets the plain least-squares fit of its blocks while merging goes on (it only
  // has to say which planes are near it; most of a noisy office's RANSAC time went to trimmed
  // refits of planes merged again right after), and the trimmed refit once at the end.
  std::vector<char> merged_into(result.planes.size(), 0);
  for (bool merged = true; merged;) {
    merged = false;
    for (size_t a = 0; a < result.planes.size() && !merged; ++a)
      for (size_t b = a + 1; b < result.planes.size() && !merged; ++b) {
        Plane& pa = result.planes[a];
        Plane& pb = result.planes[b];
        if (std::fabs(pa.normal.dot(pb.normal)) < cos_merge) continue;
        const double dab = std::fabs(pa.normal.dot(pb.point - pa.point)),
                     dba = std::fabs(pb.normal.dot(pa.point - pb.point));
        const bool coplanar = dab <= eps / 2 && dba <= eps / 2;
        const bool layer = dab <= opt.merge_distance_m && dba <= opt.merge_distance_m && side_by_side(pa, pb);
        if (!coplanar && !layer) continue;
        pa.inliers.insert(pa.inliers.end(), pb.inliers.begin(), pb.inliers.end());
        std::sort(pa.inliers.begin(), pa.inliers.end());
        if (pb.inliers.size() > pa.inliers.size() / 2 && !pb.vertical_blocks) pa.vertical_blocks = false;
        Eigen::Vector3d p = pa.point, nn = pa.normal;
        if (fit_plane(blocks, pa.inliers, p, nn)) {
          pa.point = p;
          pa.normal = nn;
        }
        result.planes.erase(result.planes.begin() + long(b));
        merged_into[a] = 1;
        merged_into.erase(merged_into.begin() + long(b));
        merged = true;
      }
  }
  for (size_t k = 0; k < result.planes.size(); ++k)
    if (merged_into[k])
      refit_trimmed(blocks, normals, result.planes[k].inliers, result.planes[k].point, result.planes[k].normal,
                    cell_set);
  // A merged plane may have become a fan; its blocks go back to the leftovers.
  for (size_t k = 0; k < result.planes.size();) {
    if (!through_sensor(result.planes[k])) {
      ++k;
      continue;
    }
    for (int b : result.planes[k].inliers) assigned[b] = 0;
    ++result.fans_refused;
    result.planes.erase(result.planes.begin() + long(k));
  }
  for (size_t k = 0; k < result.planes.size(); ++k) result.planes[k].id = int(k);

  // Orientation: horizontal planes face the sensor height, vertical ones the blocks' centroid
  // (inside the room); then extents, RMS and labels.
  Eigen::Vector3d centroid = Eigen::Vector3d::Zero();
  int nvalid = 0;
  for (int k = 0; k < n; ++k)
    if (valid_block(blocks[k])) {
      centroid += centres[k];
      ++nvalid;
    }
  if (nvalid) centroid /= nvalid;
  for (Plane& p : result.planes) {
    Eigen::Vector3d target = centroid;
    if (std::fabs(p.normal.z()) > 0.7) target = Eigen::Vector3d(p.point.x(), p.point.y(), opt.sensor_height_m);
    if (p.normal.dot(target - p.point) < 0) p.normal = -p.normal;
    fill_extent(blocks, p);
  }
  label_planes(result.planes, opt);
  for (int k = 0; k < n; ++k)
    if (assigned[k] != 1) result.leftover.push_back(k);
  result.ransac_ms = ms_since(t0);
  return result;
}

void label_planes(std::vector<Plane>& planes, const PlaneOptions& opt) {
  const double sin_l = std::sin(opt.label_angle_rad);
  const double cos_h = std::cos(opt.ramp_min_slope_rad), cos_r = std::cos(opt.ramp_max_slope_rad);
  auto horizontal = [&](const Plane& p) { return std::fabs(p.normal.z()) > cos_h; };
  auto area = [](const Plane& p) { return (p.max_u - p.min_u) * (p.max_v - p.min_v); };
  int floor = -1;
  for (size_t k = 0; k < planes.size(); ++k) {
    const Plane& p = planes[k];
    if (!horizontal(p) || std::fabs(p.point.z()) > opt.floor_max_abs_z_m || p.point.z() > opt.sensor_height_m) continue;
    if (floor < 0 || p.inliers.size() > planes[floor].inliers.size()) floor = int(k);
  }
  if (floor < 0)
    for (size_t k = 0; k < planes.size(); ++k) {
      const Plane& p = planes[k];
      if (!horizontal(p) || p.point.z() > opt.sensor_height_m) continue;
      if (floor < 0 || p.inliers.size() > planes[floor].inliers.size()) floor = int(k);
    }
  const double floor_z = floor >= 0 ? planes[floor].point.z() : -INFINITY;
  // The ceiling is the best supported horizontal plane above the sensor of at least
  // ceiling_min_area (not the highest: a piece of it seen at a grazing angle, a light fitting, can
  // come out a few cm higher and tilted by a degree or two), and so is what lies above it or
  // within a step below it (its other pieces, a recess); what is lower is a table top's
  // underside, a shelf board (table).
  int ceiling = -1;
  for (size_t k = 0; k < planes.size(); ++k) {
    const Plane& p = planes[k];
    if (!horizontal(p) || p.point.z() <= opt.sensor_height_m || area(p) < opt.ceiling_min_area_m2) continue;
    if (ceiling < 0 || p.inliers.size() > planes[ceiling].inliers.size()) ceiling = int(k);
  }
  // A floor is within a step of the main floor or below it (a pit, stairs down).
  constexpr double kStep = 0.05;
  const double ceiling_z = ceiling >= 0 ? planes[ceiling].point.z() : INFINITY;
  for (size_t k = 0; k < planes.size(); ++k) {
    Plane& p = planes[k];
    if (horizontal(p)) {
      if (int(k) == ceiling || (p.point.z() > opt.sensor_height_m && p.point.z() >= ceiling_z - kStep))
        p.label = Label::kCeiling;
      else if (floor >= 0 && p.point.z() <= floor_z + kStep)
        p.label = Label::kFloor;
      else
        p.label = Label::kTable;
    } else if (std::fabs(p.normal.z()) <= sin_l) {
      p.label = Label::kWall;
    } else {
      p.label = Label::kOther;
    }
  }
  // Ramps: sloped between ramp_min_slope and ramp_max_slope, seen from above (the normal, turned
  // towards the sensor's height, points up), with the low edge of their extent within 10 cm of
  // the floor or of a ramp's high edge (a ramp in two pieces, a landing between two ramps).  A
  // sloped plane elsewhere (a desk's tilted top, a roof light) stays `other`.
  auto z_range = [](const Plane& p) {
    double lo = INFINITY, hi = -INFINITY;
    for (double u : {p.min_u, p.max_u})
      for (double v : {p.min_v, p.max_v}) {
        const double z = (p.point + u * p.axis_u + v * p.axis_v).z();
        lo = std::min(lo, z), hi = std::max(hi, z);
      }
    return std::pair<double, double>(lo, hi);
  };
  // A horizontal plane seen from above at a ramp's high edge is a floor too: the platform, the
  // dock, the landing the ramp leads to (and a ramp may start from it).
  std::vector<double> tops;  // the high edges a ramp may start from
  if (floor >= 0) tops.push_back(floor_z);
  auto near_top = [&](double z) {
    return std::any_of(tops.begin(), tops.end(), [&](double t) { return std::fabs(z - t) <= 2 * kStep; });
  };
  for (bool grew = true; grew;) {
    grew = false;
    for (Plane& p : planes) {
      const bool sloped = p.label == Label::kOther && p.normal.z() >= cos_r && p.normal.z() <= cos_h;
      if (sloped) {
        const auto [lo, hi] = z_range(p);
        if (!near_top(lo)) continue;
        p.label = Label::kRamp;
        tops.push_back(hi);
        grew = true;
      } else if (p.label == Label::kTable && p.normal.z() > 0 && tops.size() > 1 && near_top(p.point.z())) {
        p.label = Label::kFloor;
        tops.push_back(p.point.z());
        grew = true;
      }
    }
  }
}

}  // namespace tiltmap::planes
