// The thesis' Efficient RANSAC on MLS blocks (DESIGN §6; thesis §6.5 steps 1-6, §4.4.2).
#include "plane_detector.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <random>
#include <unordered_set>

#include <Eigen/Eigenvalues>

#include "cell_index.h"

namespace tiltmap::planes {
namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

// A candidate plane and the blocks it scored (all still unassigned when it was scored).
struct Candidate {
  Eigen::Vector3d point, normal;
  bool vertical = false;
  int64_t count = 0;    // its score: inliers when it was drawn
  int64_t similar = 0;  // unassigned blocks of its kind with a normal within max_angle
};

// Unassigned blocks of one kind, as columns for a fast scoring loop.
struct Pool {
  std::vector<int> index;
  std::vector<float> cx, cy, cz, nx, ny, nz;
  void clear() { index.clear(); cx.clear(); cy.clear(); cz.clear(); nx.clear(); ny.clear(); nz.clear(); }
  void add(int k, const Eigen::Vector3d& c, const Eigen::Vector3d& n) {
    index.push_back(k);
    cx.push_back(float(c.x())); cy.push_back(float(c.y())); cz.push_back(float(c.z()));
    nx.push_back(float(n.x())); ny.push_back(float(n.y())); nz.push_back(float(n.z()));
  }
};

// Blocks within epsilon of the plane whose normal is within max_angle of its normal (unoriented);
// `inliers` may be null to only count them.
void score(const Pool& pool, const Eigen::Vector3d& p, const Eigen::Vector3d& n, double eps,
           double cos_max, std::vector<int>* inliers, int64_t& count, int64_t& similar) {
  if (inliers) inliers->clear();
  similar = 0;
  count = 0;
  const float px = float(p.x()), py = float(p.y()), pz = float(p.z());
  const float qx = float(n.x()), qy = float(n.y()), qz = float(n.z());
  const float e = float(eps), c = float(cos_max);
  const size_t m = pool.index.size();
  for (size_t k = 0; k < m; ++k) {
    float dot = std::fabs(qx * pool.nx[k] + qy * pool.ny[k] + qz * pool.nz[k]);
    if (dot < c) continue;
    ++similar;
    float d = std::fabs(qx * (pool.cx[k] - px) + qy * (pool.cy[k] - py) + qz * (pool.cz[k] - pz));
    if (d <= e) {
      ++count;
      if (inliers) inliers->push_back(pool.index[k]);
    }
  }
}

// Least-squares plane through the blocks' points (vertical blocks: bottom, middle, top).
bool fit_plane(const std::vector<Block>& blocks, const std::vector<int>& members, Eigen::Vector3d& point,
               Eigen::Vector3d& normal) {
  Eigen::Vector3d sum = Eigen::Vector3d::Zero();
  Eigen::Matrix3d outer = Eigen::Matrix3d::Zero();
  double n = 0;
  auto add = [&](const Eigen::Vector3d& p) { sum += p; outer += p * p.transpose(); n += 1; };
  for (int k : members) {
    const Block& b = blocks[k];
    if (b.vertical) {
      add({b.x, b.y, b.z - b.height});
      add(b.centre());
      add({b.x, b.y, b.z});
    } else {
      add(b.centre());
    }
  }
  if (n < 3) return false;
  Eigen::Vector3d mean = sum / n;
  Eigen::Matrix3d cov = outer / n - mean * mean.transpose();
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es(cov);
  if (es.info() != Eigen::Success) return false;
  Eigen::Vector3d nn = es.eigenvectors().col(0).normalized();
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
                   const std::vector<int>& all, Eigen::Vector3d& point, Eigen::Vector3d& normal) {
  std::vector<int> members = all;
  if (!blocks.empty() && !all.empty() && std::fabs(normal.z()) > 0.7) {
    std::unordered_set<int64_t> cells;
    auto key = [](int64_t i, int64_t j) { return (i << 32) ^ (j & 0xffffffffLL); };
    for (int k : all) cells.insert(key(blocks[k].i, blocks[k].j));
    std::vector<int> interior;
    for (int k : all) {
      const Block& b = blocks[k];
      if (cells.count(key(int64_t(b.i) + 1, b.j)) && cells.count(key(int64_t(b.i) - 1, b.j)) &&
          cells.count(key(b.i, int64_t(b.j) + 1)) && cells.count(key(b.i, int64_t(b.j) - 1)))
        interior.push_back(k);
    }
    if (interior.size() >= std::max<size_t>(10, all.size() / 3)) members = interior;
  }
  if (!fit_plane(blocks, members, point, normal)) return;
  // The core: members whose own normal is within 2 deg of the members' median normal and that lie
  // on the median plane of that normal.  More than half of a surface's blocks are interior blocks
  // with good normals, so the rim (blocks that blend a surface with its side) cannot move it.
  {
    std::vector<double> comp[3];
    for (int k : members) {
      Eigen::Vector3d n = normals[k].dot(normal) < 0 ? Eigen::Vector3d(-normals[k]) : normals[k];
      for (int a = 0; a < 3; ++a) comp[a].push_back(n[a]);
    }
    auto median_of = [](std::vector<double>& v) {
      std::nth_element(v.begin(), v.begin() + long(v.size() / 2), v.end());
      return v[v.size() / 2];
    };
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
      const double band = std::max(0.004, 2.5 * 1.4826 * median_of(tmp));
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
  // cannot tilt it, as they do a plain least-squares fit.
  const double tight = 0.004;
  auto within = [&](const Eigen::Vector3d& p, const Eigen::Vector3d& n, std::vector<int>* out) {
    int count = 0;
    for (int k : members)
      if (std::fabs(n.dot(blocks[k].centre() - p)) <= tight) {
        ++count;
        if (out) out->push_back(k);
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
    if (count > best) { best = count; best_p = a; best_n = n; }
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
        if (comp[b] < 0) { comp[b] = ncomp; stack.push_back(b); }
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
      min_u = std::min(min_u, d.dot(u)); max_u = std::max(max_u, d.dot(u));
      min_v = std::min(min_v, d.dot(v)); max_v = std::max(max_v, d.dot(v));
    }
    double dist = n.dot(b.centre() - plane.point);
    sq += dist * dist;
  }
  plane.min_u = min_u; plane.max_u = max_u; plane.min_v = min_v; plane.max_v = max_v;
  plane.rms_m = plane.inliers.empty() ? 0 : std::sqrt(sq / double(plane.inliers.size()));
}

bool valid_block(const Block& b) {
  return std::isfinite(b.x) && std::isfinite(b.y) && std::isfinite(b.z) && std::isfinite(b.height) &&
         b.height >= 0;
}

}  // namespace

const char* label_name(Label label) {
  switch (label) {
    case Label::kFloor: return "floor";
    case Label::kCeiling: return "ceiling";
    case Label::kWall: return "wall";
    case Label::kTable: return "table";
    default: return "other";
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

PlaneResult detect_planes_with_normals(const std::vector<Block>& blocks,
                                       const std::vector<Eigen::Vector3d>& normals,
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
  CellIndex index(blocks);

  Pool pools[2];  // [0] horizontal patches, [1] vertical blocks
  std::vector<int> open;  // unassigned usable blocks, for drawing the first block
  auto rebuild = [&]() {
    pools[0].clear(); pools[1].clear(); open.clear();
    for (int k = 0; k < n; ++k) {
      if (assigned[k] || !usable[k]) continue;
      pools[blocks[k].vertical ? 1 : 0].add(k, centres[k], normals[k]);
      open.push_back(k);
    }
  };
  rebuild();

  // The tilt axis; the scan centre turns around it 0.11 m away (DESIGN §4).
  auto through_sensor = [&](const Plane& p) {
    if (!std::isfinite(opt.sensor_x_m) || !std::isfinite(opt.sensor_y_m)) return false;
    Eigen::Vector3d sensor(opt.sensor_x_m, opt.sensor_y_m, opt.sensor_height_m);
    return std::fabs(p.normal.dot(sensor - p.point)) < opt.fan_distance_m;
  };
  std::vector<Candidate> live;
  std::vector<int> near;
  int64_t fruitless_draws = 0;
  // Draws one candidate (thesis §6.5 steps 1-4); false when the drawn block has too few neighbours.
  auto draw = [&]() -> bool {
    ++result.draws;
    int b0 = open[uniform(open.size())];
    const Block& a = blocks[b0];
    const Eigen::Vector3d& n0 = normals[b0];
    near.clear();
    index.for_each_near(a.i, a.j, r, [&](int o, int, int) {
      if (o == b0 || assigned[o] || !usable[o]) return;
      const Block& b = blocks[o];
      if (b.vertical != a.vertical) return;
      if (b.z - b.height > a.z + reach || a.z - a.height > b.z + reach) return;
      if (std::fabs(normals[o].dot(n0)) < cos_max) return;
      near.push_back(o);
    });
    if (near.size() < 2) return false;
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
    score(pools[c.vertical ? 1 : 0], c.point, c.normal, eps, cos_max, nullptr, c.count, c.similar);
    ++result.candidates;
    live.push_back(std::move(c));
    return true;
  };

  while (int(open.size()) >= tau && result.candidates < opt.max_candidates) {
    // Draw a batch of candidates (the thesis' t per round).
    int made = 0;
    for (int attempt = 0; made < opt.batch && attempt < 20 * opt.batch; ++attempt) {
      if (draw()) { ++made; fruitless_draws = 0; } else { ++fruitless_draws; }
    }
    if (made == 0 && fruitless_draws > 2000) break;  // nothing left that can make a plane
    if (live.empty()) continue;
    size_t best = 0;
    for (size_t c = 1; c < live.size(); ++c)
      if (live[c].count > live[best].count ||
          (live[c].count == live[best].count && live[c].similar < live[best].similar))
        best = c;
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
    score(pools[c.vertical ? 1 : 0], c.point, c.normal, eps, cos_max, &members, count, similar);
    for (int pass = 0; pass < 2; ++pass) {
      Eigen::Vector3d p = plane.point, nn = plane.normal;
      if (!fit_plane(blocks, members, p, nn)) break;
      std::vector<int> again;
      score(pools[c.vertical ? 1 : 0], p, nn, eps, cos_max, &again, count, similar);
      if (int(again.size()) < tau) break;
      plane.point = p;
      plane.normal = nn;
      members.swap(again);
    }
    if (through_sensor(plane)) {
      // The fan of a scan line, not a surface: its blocks retire (left over, never drawn again).
      ++result.fans_refused;
      for (int k : members) assigned[k] = 2;
      live.clear();
      rebuild();
      continue;
    }
    if (opt.split_components) members = largest_component(blocks, members, r);
    if (int(members.size()) < tau) continue;  // a candidate that falls apart is not a plane
    refit_trimmed(blocks, normals, members, plane.point, plane.normal);
    std::sort(members.begin(), members.end());
    plane.inliers = members;
    for (int k : members) assigned[k] = 1;
    plane.id = int(result.planes.size());
    result.planes.push_back(std::move(plane));
    // Candidates that shared blocks with the accepted plane are gone (eRANSAC).
    // The others lose the accepted blocks from their similar-normal count.
    const std::vector<int>& taken = result.planes.back().inliers;
    live.erase(std::remove_if(live.begin(), live.end(), [&](Candidate& o) {
                 if (o.vertical != result.planes.back().vertical_blocks) return false;
                 int64_t similar_taken = 0;
                 for (int k : taken) {
                   if (std::fabs(o.normal.dot(normals[k])) < cos_max) continue;
                   if (std::fabs(o.normal.dot(centres[k] - o.point)) <= eps) return true;
                   ++similar_taken;
                 }
                 o.similar -= similar_taken;
                 return false;
               }), live.end());
    rebuild();
  }

  // One surface can come out twice: once from vertical blocks and once from patches (a far wall
  // whose sparse scan lines left single-hit patches on it), or as parallel layers a few cm apart
  // (a noisy map spreads a far wall's hits over the cells in front of and behind it).  Coplanar
  // planes become one; so do parallel ones within merge_distance whose blocks lie side by side.
  const double cos_merge = std::cos(opt.max_angle_rad / 3);
  auto side_by_side = [&](const Plane& a, const Plane& b) {
    std::unordered_set<int64_t> cells;
    auto key = [](int64_t i, int64_t j) { return (i << 32) ^ (j & 0xffffffffLL); };
    for (int k : a.inliers) cells.insert(key(blocks[k].i, blocks[k].j));
    size_t near_count = 0;
    for (int k : b.inliers) {
      bool hit = false;
      for (int dj = -2; dj <= 2 && !hit; ++dj)
        for (int di = -2; di <= 2 && !hit; ++di) hit = cells.count(key(int64_t(blocks[k].i) + di, int64_t(blocks[k].j) + dj)) > 0;
      near_count += hit;
    }
    return near_count * 2 >= b.inliers.size();
  };
  for (bool merged = true; merged;) {
    merged = false;
    for (size_t a = 0; a < result.planes.size() && !merged; ++a)
      for (size_t b = a + 1; b < result.planes.size() && !merged; ++b) {
        Plane& pa = result.planes[a];
        Plane& pb = result.planes[b];
        if (std::fabs(pa.normal.dot(pb.normal)) < cos_merge) continue;
        const double dab = std::fabs(pa.normal.dot(pb.point - pa.point)), dba = std::fabs(pb.normal.dot(pa.point - pb.point));
        const bool coplanar = dab <= eps / 2 && dba <= eps / 2;
        const bool layer = dab <= opt.merge_distance_m && dba <= opt.merge_distance_m && side_by_side(pa, pb);
        if (!coplanar && !layer) continue;
        pa.inliers.insert(pa.inliers.end(), pb.inliers.begin(), pb.inliers.end());
        std::sort(pa.inliers.begin(), pa.inliers.end());
        if (pb.inliers.size() > pa.inliers.size() / 2 && !pb.vertical_blocks) pa.vertical_blocks = false;
        refit_trimmed(blocks, normals, pa.inliers, pa.point, pa.normal);
        result.planes.erase(result.planes.begin() + long(b));
        merged = true;
      }
  }
  // A merged plane may have become a fan; its blocks go back to the leftovers.
  for (size_t k = 0; k < result.planes.size();) {
    if (!through_sensor(result.planes[k])) { ++k; continue; }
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
    if (valid_block(blocks[k])) { centroid += centres[k]; ++nvalid; }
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
  const double cos_l = std::cos(opt.label_angle_rad), sin_l = std::sin(opt.label_angle_rad);
  auto horizontal = [&](const Plane& p) { return std::fabs(p.normal.z()) >= cos_l; };
  auto area = [](const Plane& p) { return (p.max_u - p.min_u) * (p.max_v - p.min_v); };
  int floor = -1;
  for (size_t k = 0; k < planes.size(); ++k) {
    const Plane& p = planes[k];
    if (!horizontal(p) || std::fabs(p.point.z()) > opt.floor_max_abs_z_m || p.point.z() > opt.sensor_height_m)
      continue;
    if (floor < 0 || p.inliers.size() > planes[floor].inliers.size()) floor = int(k);
  }
  if (floor < 0)
    for (size_t k = 0; k < planes.size(); ++k) {
      const Plane& p = planes[k];
      if (!horizontal(p) || p.point.z() > opt.sensor_height_m) continue;
      if (floor < 0 || p.inliers.size() > planes[floor].inliers.size()) floor = int(k);
    }
  const double floor_z = floor >= 0 ? planes[floor].point.z() : -INFINITY;
  int ceiling = -1;
  for (size_t k = 0; k < planes.size(); ++k) {
    const Plane& p = planes[k];
    if (!horizontal(p) || p.point.z() <= opt.sensor_height_m || area(p) < opt.ceiling_min_area_m2) continue;
    if (ceiling < 0 || p.point.z() > planes[ceiling].point.z()) ceiling = int(k);
  }
  // A floor is within a step of the main floor or below it (a pit, stairs down).
  constexpr double kStep = 0.05;
  for (size_t k = 0; k < planes.size(); ++k) {
    Plane& p = planes[k];
    if (horizontal(p)) {
      if (int(k) == ceiling) p.label = Label::kCeiling;
      else if (floor >= 0 && p.point.z() <= floor_z + kStep) p.label = Label::kFloor;
      else p.label = Label::kTable;
    } else if (std::fabs(p.normal.z()) <= sin_l) {
      p.label = Label::kWall;
    } else {
      p.label = Label::kOther;
    }
  }
}

}  // namespace tiltmap::planes
