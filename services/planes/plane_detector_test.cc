// Plane extraction on synthetic MLS block sets with known planes (orthogonal, oblique, noisy,
// with outliers), the corner of the thesis' figure 7.8, and the two acceptance tests.
#include "plane_detector.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <functional>
#include <map>
#include <random>
#include <sstream>

namespace tp = tiltmap::planes;
using Eigen::Vector3d;

namespace {

constexpr double kCell = 0.05;
constexpr double kPi = 3.14159265358979323846;

struct BlockSet {
  std::vector<tp::Block> blocks;
  std::vector<int> truth;  // index of the true plane of each block, -1 for an outlier
};

int cell_of(double v) { return int(std::floor(v / kCell)); }

// A horizontal patch per cell over [x0, x1] x [y0, y1] at height z(x, y), mean inside the cell.
void add_patches(BlockSet& s, int id, double x0, double x1, double y0, double y1,
                 const std::function<double(double, double)>& z, double noise, std::mt19937_64& rng) {
  std::normal_distribution<double> g(0, 1);
  for (int i = cell_of(x0 + 1e-9); i <= cell_of(x1 - 1e-9); ++i)
    for (int j = cell_of(y0 + 1e-9); j <= cell_of(y1 - 1e-9); ++j) {
      tp::Block b;
      b.i = i;
      b.j = j;
      b.x = float((i + 0.5) * kCell + 0.005 * g(rng));
      b.y = float((j + 0.5) * kCell + 0.005 * g(rng));
      b.z = float(z(b.x, b.y) + noise * g(rng));
      s.blocks.push_back(b);
      s.truth.push_back(id);
    }
}

// A vertical wall from (ax, ay) to (bx, by), z in [z0, z1]: one vertical block per cell it crosses.
void add_wall(BlockSet& s, int id, double ax, double ay, double bx, double by, double z0, double z1, double noise,
              std::mt19937_64& rng) {
  std::normal_distribution<double> g(0, 1);
  double len = std::hypot(bx - ax, by - ay);
  std::map<std::pair<int, int>, std::pair<Vector3d, int>> cells;
  for (double t = 0; t <= len; t += 0.005) {
    double x = ax + (bx - ax) * t / len, y = ay + (by - ay) * t / len;
    auto it = cells.try_emplace({cell_of(x), cell_of(y)}, Vector3d::Zero(), 0).first;
    auto& c = it->second;
    c.first += Vector3d(x, y, 0);
    c.second += 1;
  }
  Vector3d n(-(by - ay) / len, (bx - ax) / len, 0);
  for (auto& [ij, acc] : cells) {
    tp::Block b;
    b.i = ij.first;
    b.j = ij.second;
    Vector3d m = acc.first / acc.second + n * noise * g(rng);
    b.x = float(m.x());
    b.y = float(m.y());
    b.z = float(z1 + 0.3 * noise * g(rng));
    b.height = float(z1 - z0);
    b.vertical = true;
    s.blocks.push_back(b);
    s.truth.push_back(id);
  }
}

void add_outliers(BlockSet& s, int count, std::mt19937_64& rng) {
  std::uniform_real_distribution<double> u(0.2, 3.8), h(0.1, 2.0);
  for (int k = 0; k < count; ++k) {
    tp::Block b;
    b.x = float(u(rng));
    b.y = float(u(rng));
    b.z = float(h(rng));
    b.i = cell_of(b.x);
    b.j = cell_of(b.y);
    if (k % 2) {
      b.vertical = true;
      b.height = float(0.05 + 0.2 * u(rng) / 4);
    }
    s.blocks.push_back(b);
    s.truth.push_back(-1);
  }
}

struct TruePlane {
  Vector3d normal;
  double offset;  // normal . x = offset
};

double angle_deg(const Vector3d& a, const Vector3d& b) {
  return std::acos(std::min(1.0, std::fabs(a.normalized().dot(b.normalized())))) * 180 / kPi;
}
double offset_err(const tp::Plane& p, const TruePlane& t) {
  double s = p.normal.dot(t.normal) < 0 ? -1 : 1;
  return std::fabs(s * p.normal.dot(p.point) - t.offset);
}

// Each true plane with >= min blocks matches a found plane within 2 deg and 2 cm; every found
// plane matches a true one.
void expect_planes(const tp::PlaneResult& r, const std::vector<TruePlane>& truth, const BlockSet& s) {
  std::vector<int> blocks_of(truth.size(), 0);
  for (int t : s.truth)
    if (t >= 0) ++blocks_of[t];
  std::ostringstream found;
  for (const auto& p : r.planes)
    found << "  plane " << p.id << " n=" << p.normal.transpose() << " d=" << p.normal.dot(p.point) << " blocks "
          << p.inliers.size() << "\n";
  SCOPED_TRACE("found " + std::to_string(r.planes.size()) + " planes, " + std::to_string(r.candidates) +
               " candidates, " + std::to_string(r.leftover.size()) + " left over:\n" + found.str());
  for (size_t t = 0; t < truth.size(); ++t) {
    if (blocks_of[t] < 50) continue;
    bool found = false;
    for (const auto& p : r.planes)
      if (angle_deg(p.normal, truth[t].normal) <= 2.0 && offset_err(p, truth[t]) <= 0.02) found = true;
    EXPECT_TRUE(found) << "true plane " << t << " (" << blocks_of[t] << " blocks) not found";
  }
  for (const auto& p : r.planes) {
    bool matches = false;
    for (const auto& t : truth)
      if (angle_deg(p.normal, t.normal) <= 2.0 && offset_err(p, t) <= 0.02) matches = true;
    EXPECT_TRUE(matches) << "false plane " << p.id << " n=" << p.normal.transpose() << " at " << p.point.transpose()
                         << " with " << p.inliers.size() << " blocks";
  }
}

// A 4 x 4 m room: floor, two walls, a table top at 0.75 m, ceiling at 2.5 m.
BlockSet room(double noise, int outliers, uint64_t seed, std::vector<TruePlane>& truth) {
  std::mt19937_64 rng(seed);
  BlockSet s;
  auto flat = [](double h) { return [h](double, double) { return h; }; };
  add_patches(s, 0, 0.05, 3.95, 0.05, 3.95, flat(0.0), noise, rng);
  add_wall(s, 1, 0.0, 0.0, 4.0, 0.0, 0.0, 2.5, noise, rng);
  add_wall(s, 2, 0.0, 4.0, 0.0, 0.0, 0.0, 2.5, noise, rng);
  add_patches(s, 3, 2.0, 3.2, 2.0, 2.8, flat(0.75), noise, rng);
  add_patches(s, 4, 0.05, 3.95, 0.05, 3.95, flat(2.5), noise, rng);
  add_outliers(s, outliers, rng);
  truth = {{Vector3d::UnitZ(), 0.0},
           {Vector3d::UnitY(), 0.0},
           {Vector3d::UnitX(), 0.0},
           {Vector3d::UnitZ(), 0.75},
           {Vector3d::UnitZ(), 2.5}};
  return s;
}

}  // namespace

TEST(BlockNormals, FloorIsUpAndWallIsHorizontal) {
  std::vector<TruePlane> truth;
  BlockSet s = room(0.003, 0, 7, truth);
  tp::PlaneOptions opt;
  auto normals = tp::block_normals(s.blocks, opt);
  int checked = 0;
  for (size_t k = 0; k < s.blocks.size(); ++k) {
    if (s.truth[k] < 0) continue;
    ASSERT_GT(normals[k].norm(), 0.5) << "block " << k << " got no normal";
    double err = angle_deg(normals[k], truth[s.truth[k]].normal);
    EXPECT_LT(err, 5.0) << "block " << k << " of plane " << s.truth[k];
    ++checked;
  }
  EXPECT_GT(checked, 10000);
}

TEST(DetectPlanes, OrthogonalRoomExactAndNoisy) {
  for (double noise : {0.0, 0.005}) {
    std::vector<TruePlane> truth;
    BlockSet s = room(noise, 0, 11, truth);
    tp::PlaneResult r = tp::detect_planes(s.blocks, tp::PlaneOptions{});
    SCOPED_TRACE("noise " + std::to_string(noise));
    expect_planes(r, truth, s);
    EXPECT_EQ(r.planes.size(), truth.size());
    EXPECT_LT(r.leftover.size(), s.blocks.size() / 50);
  }
}

// A noisy map's far wall is a slab several cm thick: its hits spread in depth over a few cells,
// a column's span split into pieces.  The refit must go through its middle, not along one of its
// thin layers (what a 4 mm consensus band does: off by cm, or tilted by degrees).
TEST(DetectPlanes, ThickNoisyWallIsFittedThroughItsMiddle) {
  for (uint64_t seed : {1, 2, 3, 4, 5}) {
    std::mt19937_64 rng(seed);
    std::normal_distribution<double> g(0, 1);
    BlockSet s;
    add_patches(s, 0, 0.05, 3.95, 0.1, 3.95, [](double, double) { return 0.0; }, 0.004, rng);
    for (double x = 0.025; x < 4.0; x += 0.05)
      for (int layer = 0; layer < 2; ++layer)
        for (double z0 = 0.0; z0 < 2.5; z0 += 0.5) {
          tp::Block b;
          b.x = float(x + 0.01 * g(rng));
          b.y = float(0.06 * g(rng));  // a noisy far wall: +-6 cm in depth
          b.i = cell_of(b.x);
          b.j = cell_of(b.y);
          b.height = float(0.3 + 0.1 * std::fabs(g(rng)));
          b.z = float(z0 + b.height + 0.05 * g(rng));
          b.vertical = true;
          s.blocks.push_back(b);
          s.truth.push_back(1);
        }
    tp::PlaneOptions opt;
    tp::PlaneResult r = tp::detect_planes(s.blocks, opt);
    SCOPED_TRACE("seed " + std::to_string(seed));
    const tp::Plane* wall = nullptr;
    for (const auto& p : r.planes)
      if (std::fabs(p.normal.y()) > 0.9 && (!wall || p.inliers.size() > wall->inliers.size())) wall = &p;
    ASSERT_NE(wall, nullptr);
    // (with a 4 mm band: 1.7 deg and 4.6 cm off for seed 4, 1.4 deg and 6.2 cm for seed 5)
    EXPECT_LT(angle_deg(wall->normal, Vector3d::UnitY()), 1.0);
    EXPECT_LT(std::fabs(wall->normal.dot(wall->point)), 0.02);
  }
}

TEST(DetectPlanes, OutliersStayLeftOver) {
  std::vector<TruePlane> truth;
  BlockSet s = room(0.004, 600, 5, truth);
  tp::PlaneResult r = tp::detect_planes(s.blocks, tp::PlaneOptions{});
  expect_planes(r, truth, s);
  int outliers_taken = 0;
  for (const auto& p : r.planes)
    for (int k : p.inliers) outliers_taken += s.truth[k] < 0;
  // An outlier may lie within epsilon of a plane by chance (about 2 eps / 2 m of them), not more.
  EXPECT_LT(outliers_taken, 60);
}

TEST(DetectPlanes, ObliqueWallAndRamp) {
  std::mt19937_64 rng(3);
  BlockSet s;
  const double yaw = 30 * kPi / 180, slope = 12 * kPi / 180;
  add_patches(s, 0, 0.05, 2.5, 0.05, 4.0, [](double, double) { return 0.0; }, 0.003, rng);
  add_patches(s, 1, 2.5, 4.5, 0.05, 4.0, [&](double x, double) { return (x - 2.5) * std::tan(slope); }, 0.003, rng);
  add_wall(s, 2, 0.0, 0.0, 4.0 * std::cos(yaw), 4.0 * std::sin(yaw) - 1.0, 0.0, 2.0, 0.004, rng);
  std::vector<TruePlane> truth;
  truth.push_back({Vector3d::UnitZ(), 0.0});
  Vector3d nr(-std::sin(slope), 0, std::cos(slope));
  truth.push_back({nr, nr.dot(Vector3d(2.5, 0, 0))});
  Vector3d nw(-std::sin(yaw), std::cos(yaw), 0);
  truth.push_back({nw, nw.dot(Vector3d(0, 0, 0))});
  // The wall starts at (0, 0) and runs 30 deg off x; shift so it passes 1 m lower at x = 4 cos(yaw).
  Vector3d a(0, 0, 0), b(4.0 * std::cos(yaw), 4.0 * std::sin(yaw) - 1.0, 0);
  Vector3d dir = (b - a).normalized();
  nw = Vector3d(-dir.y(), dir.x(), 0);
  truth[2] = {nw, nw.dot(a)};
  tp::PlaneResult r = tp::detect_planes(s.blocks, tp::PlaneOptions{});
  expect_planes(r, truth, s);
  EXPECT_EQ(r.planes.size(), 3u);
}

// Thesis fig. 7.8: the floor and two walls of a corner take every block of the corner.
TEST(DetectPlanes, CornerTakesEveryBlock) {
  std::mt19937_64 rng(9);
  BlockSet s;
  add_patches(s, 0, 0.05, 3.0, 0.05, 3.0, [](double, double) { return 0.0; }, 0.002, rng);
  add_wall(s, 1, 0.0, 0.0, 3.0, 0.0, 0.0, 2.5, 0.003, rng);
  add_wall(s, 2, 0.0, 3.0, 0.0, 0.0, 0.0, 2.5, 0.003, rng);
  tp::PlaneResult r = tp::detect_planes(s.blocks, tp::PlaneOptions{});
  ASSERT_EQ(r.planes.size(), 3u);
  EXPECT_EQ(r.leftover.size(), 0u) << "blocks of the corner left over";
  for (const auto& p : r.planes) {
    double a = std::min({angle_deg(p.normal, Vector3d::UnitX()), angle_deg(p.normal, Vector3d::UnitY()),
                         angle_deg(p.normal, Vector3d::UnitZ())});
    EXPECT_LT(a, 1.0);
  }
}

// Many walls of a few blocks each next to one big floor: where the original test, computed against
// every remaining block, needs many candidates per wall and the similar-normal one a handful.
TEST(DetectPlanes, SimilarNormalTestNeedsFewerCandidates) {
  std::mt19937_64 rng(21);
  BlockSet s;
  add_patches(s, 0, 0.05, 3.95, 0.05, 3.95, [](double, double) { return 0.0; }, 0.003, rng);
  add_wall(s, 1, 0.0, 0.0, 4.0, 0.0, 0.0, 2.5, 0.004, rng);
  add_wall(s, 2, 0.0, 4.0, 0.0, 0.0, 0.0, 2.5, 0.004, rng);
  add_wall(s, 3, 4.0, 0.0, 4.0, 4.0, 0.0, 2.5, 0.004, rng);
  add_wall(s, 4, 4.0, 4.0, 0.0, 4.0, 0.0, 2.5, 0.004, rng);
  add_wall(s, 5, 1.0, 0.5, 1.0, 3.5, 0.0, 1.0, 0.004, rng);  // a partition, 1 m high
  add_outliers(s, 100, rng);
  std::vector<TruePlane> truth = {{Vector3d::UnitZ(), 0.0}, {Vector3d::UnitY(), 0.0}, {Vector3d::UnitX(), 0.0},
                                  {Vector3d::UnitX(), 4.0}, {Vector3d::UnitY(), 4.0}, {Vector3d::UnitX(), 1.0}};
  tp::PlaneOptions similar, original;
  original.similar_normal_test = false;
  tp::PlaneResult a = tp::detect_planes(s.blocks, similar);
  tp::PlaneResult b = tp::detect_planes(s.blocks, original);
  EXPECT_LT(a.candidates * 3, b.candidates) << a.candidates << " vs " << b.candidates;
  expect_planes(a, truth, s);
  expect_planes(b, truth, s);
  // The original test never accepts a wrong plane either; it only takes longer.
  for (const auto& p : b.planes) {
    bool matches = false;
    for (const auto& t : truth)
      if (angle_deg(p.normal, t.normal) <= 2.0 && offset_err(p, t) <= 0.02) matches = true;
    EXPECT_TRUE(matches);
  }
}

TEST(DetectPlanes, LabelsFloorWallsTableCeiling) {
  std::vector<TruePlane> truth;
  BlockSet s = room(0.003, 0, 4, truth);
  tp::PlaneOptions opt;
  opt.sensor_height_m = 1.1;
  tp::PlaneResult r = tp::detect_planes(s.blocks, opt);
  int floors = 0, walls = 0, tables = 0, ceilings = 0;
  for (const auto& p : r.planes) {
    switch (p.label) {
      case tp::Label::kFloor:
        ++floors;
        EXPECT_NEAR(p.point.z(), 0.0, 0.01);
        EXPECT_GT(p.normal.z(), 0.99);
        break;
      case tp::Label::kWall:
        ++walls;
        break;
      case tp::Label::kTable:
        ++tables;
        EXPECT_NEAR(p.point.z(), 0.75, 0.01);
        break;
      case tp::Label::kCeiling:
        ++ceilings;
        EXPECT_NEAR(p.point.z(), 2.5, 0.01);
        EXPECT_LT(p.normal.z(), -0.99);
        break;
      default:
        ADD_FAILURE() << "plane " << p.id << " labelled other";
    }
  }
  EXPECT_EQ(floors, 1);
  EXPECT_EQ(walls, 2);
  EXPECT_EQ(tables, 1);
  EXPECT_EQ(ceilings, 1);
  // Walls face into the room; the extent covers the wall.
  for (const auto& p : r.planes)
    if (p.label == tp::Label::kWall) {
      EXPECT_GT(p.normal.dot(Vector3d(2, 2, 1) - p.point), 0);
      EXPECT_NEAR(p.max_u - p.min_u, 4.0, 0.1);
      EXPECT_NEAR(p.max_v - p.min_v, 2.5, 0.05);
    }
}

TEST(DetectPlanes, SameSeedSameAnswer) {
  std::vector<TruePlane> truth;
  BlockSet s = room(0.004, 200, 8, truth);
  tp::PlaneOptions opt;
  tp::PlaneResult a = tp::detect_planes(s.blocks, opt), b = tp::detect_planes(s.blocks, opt);
  ASSERT_EQ(a.planes.size(), b.planes.size());
  EXPECT_EQ(a.candidates, b.candidates);
  for (size_t k = 0; k < a.planes.size(); ++k) {
    EXPECT_EQ(a.planes[k].inliers, b.planes[k].inliers);
    EXPECT_EQ(a.planes[k].normal, b.planes[k].normal);
  }
}

TEST(DetectPlanes, EmptyTinyAndNaNInputsDoNotCrash) {
  tp::PlaneOptions opt;
  EXPECT_TRUE(tp::detect_planes({}, opt).planes.empty());
  std::vector<tp::Block> few(5);
  EXPECT_TRUE(tp::detect_planes(few, opt).planes.empty());
  std::vector<TruePlane> truth;
  BlockSet s = room(0.0, 0, 2, truth);
  for (size_t k = 0; k < s.blocks.size(); k += 97) s.blocks[k].z = NAN;
  tp::PlaneResult r = tp::detect_planes(s.blocks, opt);
  EXPECT_EQ(r.planes.size(), 5u);
  for (const auto& p : r.planes)
    for (int k : p.inliers) EXPECT_TRUE(std::isfinite(s.blocks[k].z));
}

// Cells a billion apart (a hostile or broken snapshot) take the sparse indexes, not a dense table
// over the bounding box; the room is still found.
TEST(DetectPlanes, FarApartCellsTakeTheSparseIndex) {
  std::vector<TruePlane> truth;
  BlockSet s = room(0.0, 0, 3, truth);
  const size_t n = s.blocks.size();
  tp::Block far = s.blocks[0];
  far.i += 1'000'000'000;
  far.j -= 1'000'000'000;
  far.x += 5e7f;
  s.blocks.push_back(far);
  s.truth.push_back(-1);
  tp::PlaneResult r = tp::detect_planes(s.blocks, tp::PlaneOptions{});
  ASSERT_EQ(r.normals.size(), n + 1);
  s.blocks.pop_back();
  s.truth.pop_back();
  r.normals.pop_back();
  for (auto& p : r.planes) p.inliers.erase(std::remove(p.inliers.begin(), p.inliers.end(), int(n)), p.inliers.end());
  expect_planes(r, truth, s);
}

TEST(CandidatesNeeded, ThesisExample) {
  // A third of the blocks needs 122 candidates for 0.99 (thesis §6.5 step 5).
  EXPECT_NEAR(tp::candidates_needed(1, 3, 0.99), 122.0, 0.5);
}

// The ceiling is the best supported plane above the sensor, not the highest: a small piece seen
// at a grazing angle 6 cm higher (the real corridor's case) is a piece of the ceiling too, and a
// table top's underside above the sensor stays a table.
TEST(LabelPlanes, TheCeilingIsTheBestSupportedPlaneAboveTheSensor) {
  auto horizontal = [](double z, int inliers, double side) {
    tp::Plane p;
    p.point = Eigen::Vector3d(0, 0, z);
    p.normal = Eigen::Vector3d(0, 0, -1);
    p.inliers.assign(static_cast<size_t>(inliers), 0);
    p.min_u = p.min_v = -side / 2;
    p.max_u = p.max_v = side / 2;
    return p;
  };
  std::vector<tp::Plane> planes = {horizontal(2.44, 5651, 8.0), horizontal(2.50, 368, 1.5), horizontal(0.85, 300, 1.2),
                                   horizontal(0.0, 9000, 9.0)};
  planes[3].normal = Eigen::Vector3d(0, 0, 1);
  tp::PlaneOptions opt;
  opt.sensor_height_m = 0.6;
  tp::label_planes(planes, opt);
  EXPECT_EQ(planes[0].label, tp::Label::kCeiling);
  EXPECT_EQ(planes[1].label, tp::Label::kCeiling);
  EXPECT_EQ(planes[2].label, tp::Label::kTable);
  EXPECT_EQ(planes[3].label, tp::Label::kFloor);
}

// A ramp: sloped 3-20°, seen from above, starting at the floor (or at another ramp's top); a
// sloped plane elsewhere stays `other`, a plane sloped less than 3° is horizontal; the platform at
// a ramp's top is floor.
TEST(LabelPlanes, ARampStartsAtTheFloor) {
  auto sloped = [](double deg, Eigen::Vector3d centre, double half_u) {
    tp::Plane p;
    const double a = deg * M_PI / 180;
    p.normal = Eigen::Vector3d(-std::sin(a), 0, std::cos(a));
    p.axis_u = Eigen::Vector3d(std::cos(a), 0, std::sin(a));
    p.axis_v = Eigen::Vector3d(0, 1, 0);
    p.point = centre;
    p.min_u = -half_u, p.max_u = half_u, p.min_v = -0.5, p.max_v = 0.5;
    p.inliers.assign(200, 0);
    return p;
  };
  const double a = 8 * M_PI / 180, half = 1.0;
  std::vector<tp::Plane> planes = {
      sloped(0, {0, 0, 0}, 4.0),                                                      // the floor
      sloped(8, {2 + half * std::cos(a), 0, half * std::sin(a)}, half),               // ramp from the floor
      sloped(8, {2 + 3 * half * std::cos(a), 0, 3 * half * std::sin(a)}, half),       // its second piece
      sloped(12, {0, 3, 0.75}, 0.4),                                                  // a desk's tilted top
      sloped(2, {0, -3, 0.01}, 1.0),                                                  // a floor 2° off
      sloped(0, {2 + 4 * half * std::cos(a) + 0.6, 0, 4 * half * std::sin(a)}, 0.6),  // the platform
      sloped(0, {-2, 3, 0.75}, 0.5),                                                  // a table top
  };
  tp::PlaneOptions opt;
  opt.sensor_height_m = 1.0;
  tp::label_planes(planes, opt);
  EXPECT_EQ(planes[0].label, tp::Label::kFloor);
  EXPECT_EQ(planes[1].label, tp::Label::kRamp);
  EXPECT_EQ(planes[2].label, tp::Label::kRamp);
  EXPECT_EQ(planes[3].label, tp::Label::kOther);
  EXPECT_EQ(planes[4].label, tp::Label::kFloor);
  EXPECT_EQ(planes[5].label, tp::Label::kFloor);  // at the ramp's top: ground it leads to
  EXPECT_EQ(planes[6].label, tp::Label::kTable);  // 0.75 m: not at any ramp's top
  EXPECT_STREQ(tp::label_name(tp::Label::kRamp), "ramp");
}
