// tiltmap-nav-offline: a second MRPT program, no bus.  Loads nav_grid.gridmap from disk with
// MRPT's own stream and archive, and (optionally) dumps its cells, plans with PlannerSimple2D and
// drives the simulated robot with the reactive navigator; prints what happened, one item a line.
//
//   tiltmap-nav-offline nav_grid.gridmap [--cells OUT] [--start X Y TH] [--goal X Y]
//                       [--robot-radius R] [--unknown-is-obstacle] [--ini REACTIVE.ini]
//
// --ini: the reactive navigator's MRPT .ini (default: the shipped holonomic.ini); a relative name
// is looked for in the working directory, then among the shipped examples (services/nav/).
#include <mrpt/io/CFileGZInputStream.h>
#include <mrpt/serialization/CArchive.h>

#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <string>

#include "nav_core.h"

#ifndef TILTMAP_VERSION
#define TILTMAP_VERSION "unknown"
#endif

namespace tn = tiltmap::nav;

int main(int argc, char** argv) {
  const char* usage =
      "usage: tiltmap-nav-offline GRIDMAP [--cells OUT] [--start X Y TH] [--goal X Y] "
      "[--robot-radius R] [--unknown-is-obstacle] [--max-speed V] [--ini REACTIVE.ini]\n"
      "       tiltmap-nav-offline --help | --version\n";
  if (argc >= 2 && std::strcmp(argv[1], "--help") == 0) {
    std::fputs(usage, stdout);
    return 0;
  }
  if (argc >= 2 && std::strcmp(argv[1], "--version") == 0) {
    std::printf("tiltmap-nav-offline %s\n", TILTMAP_VERSION);
    return 0;
  }
  if (argc < 2) {
    std::fputs(usage, stderr);
    return 2;
  }
  tn::NavParams params;
  std::string cells_out, ini_name = "holonomic.ini";
  bool have_goal = false, scan_at = false;
  double sx = 0, sy = 0;
  mrpt::math::TPose2D start(0, 0, 0);
  mrpt::math::TPoint2D goal(0, 0);
  for (int i = 2; i < argc; ++i) {
    std::string a = argv[i];
    auto need = [&](int n) {
      if (i + n >= argc) {
        std::fprintf(stderr, "%s needs %d values\n", a.c_str(), n);
        std::exit(2);
      }
    };
    if (a == "--cells") {
      need(1);
      cells_out = argv[++i];
    } else if (a == "--start") {
      need(3);
      start.x = std::atof(argv[++i]);
      start.y = std::atof(argv[++i]);
      start.phi = std::atof(argv[++i]);
    } else if (a == "--goal") {
      need(2);
      goal.x = std::atof(argv[++i]);
      goal.y = std::atof(argv[++i]);
      have_goal = true;
    } else if (a == "--robot-radius") {
      need(1);
      params.robot_radius_m = std::atof(argv[++i]);
    } else if (a == "--max-speed") {
      need(1);
      params.max_speed_m_s = std::atof(argv[++i]);
    } else if (a == "--unknown-is-obstacle")
      params.unknown_is_obstacle = true;
    else if (a == "--ini") {
      need(1);
      ini_name = argv[++i];
    } else if (a == "--scan") {
      need(2);
      scan_at = true;
      sx = std::atof(argv[++i]);
      sy = std::atof(argv[++i]);
    } else {
      std::fprintf(stderr, "unknown argument %s\n", a.c_str());
      return 2;
    }
  }
  tn::ReactiveIni ini;
  try {
    ini = tn::read_reactive_ini(tn::resolve_ini(ini_name, {tn::shipped_ini_dir()}));
  } catch (const std::exception& e) {
    std::fprintf(stderr, "%s\n", e.what());
    return 1;
  }
  mrpt::maps::COccupancyGridMap2D grid;
  try {
    mrpt::io::CFileGZInputStream f(argv[1]);  // reads a plain or a gzip'd serialization
    mrpt::serialization::archiveFrom(f) >> grid;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "cannot load %s as an MRPT COccupancyGridMap2D: %s\n", argv[1], e.what());
    return 1;
  }
  std::printf("grid %u %u %.6f %.6f %.6f\n", grid.getSizeX(), grid.getSizeY(), grid.getXMin(), grid.getYMin(),
              grid.getResolution());
  if (!cells_out.empty()) {  // getCell() of every cell, row-major from (x_min, y_min), as 0..255
    std::ofstream out(cells_out, std::ios::binary);
    for (unsigned y = 0; y < grid.getSizeY(); ++y)
      for (unsigned x = 0; x < grid.getSizeX(); ++x) {
        const auto v =
            static_cast<unsigned char>(std::lround(grid.getCell(static_cast<int>(x), static_cast<int>(y)) * 255));
        out.put(static_cast<char>(v));
      }
  }
  if (scan_at) {  // the virtual laser the reactive navigator senses with, at (sx, sy)
    try {
      tn::GridNavigator nav(params, ini);
      nav.set_grid(grid);
      nav.set_pose({sx, sy, 0});
      for (const auto& p : nav.sense()) std::printf("obstacle %.3f %.3f\n", p.x, p.y);
    } catch (const std::exception& e) {
      std::fprintf(stderr, "%s\n", e.what());
      return 1;
    }
  }
  if (!have_goal) return 0;
  try {
    tn::GridNavigator nav(params, ini);
    nav.set_grid(grid);
    nav.set_pose(start);
    tn::PlannedPath path;
    nav.navigate_to(goal, &path);
    std::printf("path %d %.4f %zu\n", path.found ? 1 : 0, path.length_m, path.points.size());
    for (const auto& p : path.points) std::printf("waypoint %.4f %.4f\n", p.x, p.y);
    if (!path.found) return 3;
    tn::NavState s = tn::NavState::kNavigating;
    int steps = 0;
    while (s == tn::NavState::kNavigating) {
      s = nav.step();
      ++steps;
      const auto p = nav.pose();
      const auto v = nav.velocity();
      std::printf("pose %.3f %.4f %.4f %.4f %.4f %.4f %.4f\n", nav.sim_time(), p.x, p.y, p.phi, v.vx, v.vy, v.omega);
    }
    std::printf("result %s %d %s\n", tn::state_name(s), steps, nav.last_error().c_str());
    return s == tn::NavState::kReached ? 0 : 4;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "navigation failed: %s\n", e.what());
    return 1;
  }
}
