// Times plane extraction on one map: ours with the similar-normal test and with the original test,
// and CGAL's Efficient RANSAC (planes only) on the block centres with the same normals.  Prints
// one JSON object (timings, candidates, the planes of each method) for bench/planes/run.
//
//   tiltmap-planes-bench --config services/planes/planes.toml --input office.snap --repeat 15
#include <CGAL/Exact_predicates_inexact_constructions_kernel.h>
#include <CGAL/Shape_detection/Efficient_RANSAC.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <ctime>
#include <iostream>
#include <sstream>
#include <stdexcept>
#include <string>

#include "planes_io.h"
#include "tiltmap/cpu_time.h"

namespace tp = tiltmap::planes;
using Clock = std::chrono::steady_clock;

namespace {

using Kernel = CGAL::Exact_predicates_inexact_constructions_kernel;
using PointWithNormal = std::pair<Kernel::Point_3, Kernel::Vector_3>;
using PwnVector = std::vector<PointWithNormal>;
using Traits =
    CGAL::Shape_detection::Efficient_RANSAC_traits<Kernel, PwnVector, CGAL::First_of_pair_property_map<PointWithNormal>,
                                                   CGAL::Second_of_pair_property_map<PointWithNormal>>;
using EfficientRansac = CGAL::Shape_detection::Efficient_RANSAC<Traits>;
using CgalPlane = CGAL::Shape_detection::Plane<Traits>;

double ms(Clock::time_point a, Clock::time_point b) { return std::chrono::duration<double, std::milli>(b - a).count(); }

// This thread's CPU time (ms): on a shared machine (other builds, a VM's stolen time) the wall
// clock says more about the neighbours than about the code; both are reported.
double cpu_ms() { return tiltmap::thread_cpu_seconds() * 1e3; }

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v.empty() ? 0 : v[v.size() / 2];
}

std::string vec(const Eigen::Vector3d& v) {
  std::ostringstream o;
  o.precision(7);
  o << "[" << v.x() << ", " << v.y() << ", " << v.z() << "]";
  return o.str();
}

std::string plane_json(int id, const Eigen::Vector3d& point, const Eigen::Vector3d& normal, const std::vector<int>& inl,
                       const char* label) {
  std::ostringstream o;
  o << "{\"id\": " << id << ", \"point\": " << vec(point) << ", \"normal\": " << vec(normal) << ", \"label\": \""
    << label << "\", \"inliers\": [";
  for (size_t k = 0; k < inl.size(); ++k) o << (k ? ", " : "") << inl[k];
  o << "]}";
  return o.str();
}

struct Run {
  double ms_median = 0, ms_min = 0, normals_ms = 0, cpu_ms = 0;
  int64_t candidates = 0, draws = 0, fans = 0;
  double ransac_ms = 0;
  std::string planes = "[]";
};

Run run_ours(const std::vector<tp::Block>& blocks, const tp::PlaneOptions& opt, int repeat) {
  Run run;
  std::vector<double> total, normals, ransac, cpu;
  tp::PlaneResult r;
  for (int k = 0; k < repeat; ++k) {
    auto t0 = Clock::now();
    const double c0 = cpu_ms();
    r = tp::detect_planes(blocks, opt);
    cpu.push_back(cpu_ms() - c0);
    total.push_back(ms(t0, Clock::now()));
    normals.push_back(r.normals_ms);
    ransac.push_back(r.ransac_ms);
  }
  run.ms_median = median(total);
  run.ms_min = *std::min_element(total.begin(), total.end());
  run.normals_ms = median(normals);
  run.ransac_ms = median(ransac);
  run.cpu_ms = median(cpu);
  run.candidates = r.candidates;
  run.draws = r.draws;
  run.fans = r.fans_refused;
  std::ostringstream o;
  for (size_t k = 0; k < r.planes.size(); ++k)
    o << (k ? ", " : "")
      << plane_json(r.planes[k].id, r.planes[k].point, r.planes[k].normal, r.planes[k].inliers,
                    tp::label_name(r.planes[k].label));
  run.planes = "[" + o.str() + "]";
  return run;
}

Run run_cgal(const std::vector<tp::Block>& blocks, const std::vector<Eigen::Vector3d>& normals,
             const tp::PlaneOptions& opt, int repeat) {
  Run run;
  PwnVector points;
  std::vector<int> index;  // CGAL point -> block
  for (size_t k = 0; k < blocks.size(); ++k) {
    if (normals[k].squaredNorm() < 0.5 || !std::isfinite(blocks[k].z)) continue;
    Eigen::Vector3d c = blocks[k].centre();
    points.emplace_back(Kernel::Point_3(c.x(), c.y(), c.z()),
                        Kernel::Vector_3(normals[k].x(), normals[k].y(), normals[k].z()));
    index.push_back(int(k));
  }
  EfficientRansac::Parameters params;
  params.probability = 1.0 - opt.probability;
  params.min_points = std::size_t(opt.min_inliers);
  params.epsilon = opt.epsilon_m;
  params.cluster_epsilon = 2.0 * opt.cell_size_m;  // blocks are one cell apart
  params.normal_threshold = std::cos(opt.max_angle_rad);
  std::vector<double> times, cpu;
  std::string planes;
  for (int k = 0; k < repeat; ++k) {
    PwnVector input = points;
    auto t0 = Clock::now();
    const double c0 = cpu_ms();
    EfficientRansac ransac;
    ransac.set_input(input);
    ransac.add_shape_factory<CgalPlane>();
    ransac.preprocess();
    ransac.detect(params);
    cpu.push_back(cpu_ms() - c0);
    times.push_back(ms(t0, Clock::now()));
    std::ostringstream o;
    int id = 0;
    for (const auto& shape : ransac.shapes()) {
      const CgalPlane* p = dynamic_cast<const CgalPlane*>(shape.get());
      if (!p) continue;
      Kernel::Plane_3 pl = *p;
      Eigen::Vector3d n(pl.a(), pl.b(), pl.c());
      double len = n.norm();
      n /= len;
      std::vector<int> inl;
      Eigen::Vector3d bary = Eigen::Vector3d::Zero();
      for (std::size_t q : p->indices_of_assigned_points()) {
        inl.push_back(index[q]);
        bary += blocks[index[q]].centre();
      }
      if (!inl.empty()) bary /= double(inl.size());
      Eigen::Vector3d point = bary - n * (n.dot(bary) + pl.d() / len);
      o << (id ? ", " : "") << plane_json(id, point, n, inl, "other");
      ++id;
    }
    planes = "[" + o.str() + "]";
  }
  run.ms_median = median(times);
  run.ms_min = *std::min_element(times.begin(), times.end());
  run.cpu_ms = median(cpu);
  run.planes = planes;
  return run;
}

}  // namespace

int main(int argc, char** argv) {
  try {
    tiltmap::Config config = tiltmap::Config::from_args(argc, argv);
    tp::PlaneOptions opt = tp::options_from_config(config);
    tp::MapInput input = tp::read_map_file(config.get_string("input", ""));
    const int repeat = int(config.get_int("repeat", 15));
    std::vector<tp::Block> blocks = tp::blocks_from_list(input.body);
    if (input.body.cell_size_m > 0) opt.cell_size_m = input.body.cell_size_m;

    std::vector<Eigen::Vector3d> normals;
    std::vector<double> normal_times, normal_cpu;
    for (int k = 0; k < repeat; ++k) {
      auto t0 = Clock::now();
      const double c0 = cpu_ms();
      normals = tp::block_normals(blocks, opt);
      normal_cpu.push_back(cpu_ms() - c0);
      normal_times.push_back(ms(t0, Clock::now()));
    }
    // --methods similar,original,cgal (the default: all three); e.g. `--methods similar` to profile one.
    const std::string methods = "," + config.get_string("methods", "similar,original,cgal") + ",";
    auto wanted = [&](const char* m) { return methods.find("," + std::string(m) + ",") != std::string::npos; };
    // --dump_normals FILE: the block normals as CSV (nx, ny, nz per block, in block order).
    if (const std::string dump = config.get_string("dump_normals", ""); !dump.empty()) {
      FILE* f = std::fopen(dump.c_str(), "w");
      if (!f) throw std::runtime_error("cannot write " + dump);
      for (const auto& nn : normals) std::fprintf(f, "%.7f,%.7f,%.7f\n", nn.x(), nn.y(), nn.z());
      std::fclose(f);
    }
    Run similar, original, cgal;
    // Ours and CGAL in alternate rounds, so that both see the same state of the machine (this VM's
    // speed drifts by 2x within an hour), and the median of the rounds' own ratios.
    double round_ratio = 0, round_ratio_with_normals = 0;
    if (wanted("similar") && wanted("cgal")) {
      std::vector<double> total, normals_ms, ransac, cpu, cgal_ms, cgal_cpu, ratio, ratio_n;
      for (int k = 0; k < repeat; ++k) {
        similar = run_ours(blocks, opt, 1);
        cgal = run_cgal(blocks, normals, opt, 1);
        total.push_back(similar.ms_median);
        normals_ms.push_back(similar.normals_ms);
        ransac.push_back(similar.ransac_ms);
        cpu.push_back(similar.cpu_ms);
        cgal_ms.push_back(cgal.ms_median);
        cgal_cpu.push_back(cgal.cpu_ms);
        ratio.push_back(cgal.ms_median / std::max(1e-6, similar.ransac_ms));
        ratio_n.push_back((cgal.ms_median + similar.normals_ms) / std::max(1e-6, similar.ms_median));
      }
      similar.ms_median = median(total);
      similar.ms_min = *std::min_element(total.begin(), total.end());
      similar.normals_ms = median(normals_ms);
      similar.ransac_ms = median(ransac);
      similar.cpu_ms = median(cpu);
      cgal.ms_min = *std::min_element(cgal_ms.begin(), cgal_ms.end());
      cgal.ms_median = median(cgal_ms);
      cgal.cpu_ms = median(cgal_cpu);
      round_ratio = median(ratio);
      round_ratio_with_normals = median(ratio_n);
    } else {
      if (wanted("similar")) similar = run_ours(blocks, opt, repeat);
      if (wanted("cgal")) cgal = run_cgal(blocks, normals, opt, repeat);
    }
    tp::PlaneOptions original_opt = opt;
    original_opt.similar_normal_test = false;
    if (wanted("original")) original = run_ours(blocks, original_opt, std::max(1, repeat / 3));
    std::printf("{\"nblocks\": %d, \"normals_ms\": %.4f, \"normals_cpu_ms\": %.4f,\n", input.body.nblocks,
                median(normal_times), median(normal_cpu));
    for (auto [name, r] : {std::pair<const char*, Run*>{"similar", &similar}, {"original", &original}, {"cgal", &cgal}})
      std::printf(
          " \"%s\": {\"ms\": %.4f, \"ms_min\": %.4f, \"cpu_ms\": %.4f, \"normals_ms\": %.4f, \"ransac_ms\": %.4f, "
          "\"candidates\": %lld, "
          "\"draws\": %lld, \"fans_refused\": %lld, \"planes\": %s},\n",
          name, r->ms_median, r->ms_min, r->cpu_ms, r->normals_ms, r->ransac_ms, static_cast<long long>(r->candidates),
          static_cast<long long>(r->draws), static_cast<long long>(r->fans), r->planes.c_str());
    std::printf(" \"round_ratio\": %.4f, \"round_ratio_with_normals\": %.4f,\n", round_ratio, round_ratio_with_normals);
    std::printf(" \"repeat\": %d}\n", repeat);
    return 0;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "tiltmap-planes-bench: %s\n", e.what());
    return 2;
  }
}
