// A module that is not MRPT reading tiltmap's navigation grid, in C++: it subscribes to NAV_GRID,
// decodes each message with lcm-cpp, zlib and the generated nav_grid_t.hpp only (none of the
// project's libraries), refuses a grid whose status is an error, prints a one-line summary and
// plans a shortest 8-connected path over the free cells. The same program as nav_grid_consumer.py,
// with the same output.
//
//   build/cmake/bin/tiltmap-example-nav-grid-consumer --once --goal 6.3 4.7
//   build/cmake/bin/tiltmap-example-nav-grid-consumer --start 2 3 --goal 6.3 4.7 --lcm-url udpm://...
//
// The grid (lcmtypes/nav_grid_t.lcm): `classes` is an int8 raster, one byte a cell, row-major
// from (x_min_m, y_min_m), x along a row, y upward, zlib-compressed when encoding == 1; values
// UNKNOWN 0, FREE 1, OBSTACLE 2, NEGATIVE_OBSTACLE 3. status OK and NO_POSE are grids to use;
// NO_GROUND and OFF_MAP are all-unknown grids made for a pose where the robot cannot stand.
// A diagonal step is taken only when both cells beside it are free too (no squeezing between two
// obstacles that touch at a corner). The laser never sees the floor right round the robot, so on a
// fresh grid the robot's free footprint sits in a ring of unknown cells: --through-unknown lets the
// path cross unknown cells (services/nav's default), never an obstacle or a drop. Exit code with
// --once: 0 a path (or no --goal), 1 no path, 3 the grid was refused (2 is a bad command line).
#include <zlib.h>

#include <algorithm>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <functional>
#include <lcm/lcm-cpp.hpp>
#include <limits>
#include <queue>
#include <stdexcept>
#include <string>
#include <tiltmap_lcm/nav_grid_t.hpp>
#include <utility>
#include <vector>

using tiltmap_lcm::nav_grid_t;

#ifndef TILTMAP_VERSION
#define TILTMAP_VERSION "unknown"
#endif

namespace {

const char* const CLASS_NAMES[4] = {"unknown", "free", "obstacle", "negative_obstacle"};
const char* const STATUS_NAMES[4] = {"OK", "NO_POSE", "NO_GROUND", "OFF_MAP"};
const long MAX_CELLS = 16L << 20;                  // a bound on width * height: a message cannot make us allocate more
const int8_t ENCODING_RAW = 0, ENCODING_ZLIB = 1;  // mls_snapshot_t.RAW / ZLIB

volatile std::sig_atomic_t g_stop = 0;

// A grid read and checked: the message and its raster, cls[iy * width + ix].
struct Grid {
  nav_grid_t msg;
  std::vector<int8_t> cls;
  int at(int ix, int iy) const { return cls[static_cast<size_t>(iy) * msg.width + ix]; }
};

struct Point {
  double x, y;
};

// Decodes and checks one message; throws std::runtime_error with the reason. The bus has no
// authentication, so sizes, counts and the inflated length are never trusted.
Grid decode_grid(const void* data, int size) {
  Grid g;
  if (g.msg.decode(data, 0, size) != size) throw std::runtime_error("does not decode as nav_grid_t");
  const nav_grid_t& m = g.msg;
  if (m.width <= 0 || m.height <= 0 || static_cast<long>(m.width) * m.height > MAX_CELLS)
    throw std::runtime_error("bad size " + std::to_string(m.width) + "x" + std::to_string(m.height));
  if (!(std::isfinite(m.resolution_m) && m.resolution_m > 0 && std::isfinite(m.x_min_m) && std::isfinite(m.y_min_m)))
    throw std::runtime_error("resolution or origin not a positive finite number");
  if (m.n_class_bytes != static_cast<int32_t>(m.classes.size()))
    throw std::runtime_error("classes' length disagrees with n_class_bytes");
  const size_t cells = static_cast<size_t>(m.width) * m.height;
  g.cls.resize(cells);
  if (m.encoding == ENCODING_ZLIB) {
    // uncompress() stops at the buffer's end: a stream inflating to more than width * height
    // cells is Z_BUF_ERROR, never a bigger allocation.
    uLongf got = cells;
    int rc = uncompress(reinterpret_cast<Bytef*>(g.cls.data()), &got, m.classes.data(), m.classes.size());
    if (rc == Z_BUF_ERROR)
      throw std::runtime_error("classes inflate to more than width * height cells, or are cut short");
    if (rc != Z_OK) throw std::runtime_error(std::string("classes do not inflate (zlib: ") + zError(rc) + ")");
    if (got != cells)
      throw std::runtime_error("classes hold " + std::to_string(got) + " cells, width * height is " +
                               std::to_string(cells));
  } else if (m.encoding == ENCODING_RAW) {
    if (m.classes.size() != cells)
      throw std::runtime_error("classes hold " + std::to_string(m.classes.size()) + " cells, width * height is " +
                               std::to_string(cells));
    std::memcpy(g.cls.data(), m.classes.data(), cells);
  } else {
    throw std::runtime_error("unknown encoding " + std::to_string(m.encoding));
  }
  for (int8_t c : g.cls)
    if (c < 0 || c > 3) throw std::runtime_error("a class value outside 0..3");
  if (m.status < 0 || m.status > 3) throw std::runtime_error("unknown status " + std::to_string(m.status));
  return g;
}

void print_summary(const Grid& g) {
  const nav_grid_t& m = g.msg;
  long counts[4] = {0, 0, 0, 0};
  for (int8_t c : g.cls) ++counts[c];  // counted on the raster, the grid itself
  std::string status = STATUS_NAMES[m.status];
  if (!m.status_detail.empty()) status += " (" + m.status_detail + ")";
  std::printf("NAV_GRID %dx%d cells of %.3f m from (%.3f, %.3f), status %s: %s %ld, %s %ld, %s %ld, %s %ld\n", m.width,
              m.height, m.resolution_m, m.x_min_m, m.y_min_m, status.c_str(), CLASS_NAMES[0], counts[0], CLASS_NAMES[1],
              counts[1], CLASS_NAMES[2], counts[2], CLASS_NAMES[3], counts[3]);
}

// A* over the passable cells, 8-connected, a step costing 1 or sqrt(2) cells, the octile distance as
// the heuristic (never more than the true cost, so the path is a shortest one). Returns the cell
// indices (iy * width + ix) from start to goal, empty when the goal cannot be reached.
std::vector<int> shortest_path(const Grid& g, const std::vector<bool>& passable, int start, int goal) {
  const int w = g.msg.width, h = g.msg.height;
  const double diagonal = std::sqrt(2.0);
  auto free_at = [&](int ix, int iy) { return passable[static_cast<size_t>(iy) * w + ix]; };
  auto octile = [&](int cell) {
    int dx = std::abs(cell % w - goal % w), dy = std::abs(cell / w - goal / w);
    return std::max(dx, dy) + (diagonal - 1.0) * std::min(dx, dy);
  };
  std::vector<double> cost(g.cls.size(), std::numeric_limits<double>::infinity());
  std::vector<int> came_from(g.cls.size(), -1);
  using Entry = std::pair<double, int>;  // (cost so far + heuristic, cell)
  std::priority_queue<Entry, std::vector<Entry>, std::greater<Entry>> frontier;
  cost[start] = 0.0;
  frontier.push({octile(start), start});
  while (!frontier.empty()) {
    auto [f, cell] = frontier.top();
    frontier.pop();
    if (cell == goal) {
      std::vector<int> path;
      for (int c = goal; c != -1; c = came_from[c]) path.push_back(c);
      return {path.rbegin(), path.rend()};
    }
    if (f > cost[cell] + octile(cell) + 1e-9) continue;  // an older, longer entry for this cell
    const int ix = cell % w, iy = cell / w;
    for (int dy = -1; dy <= 1; ++dy) {
      for (int dx = -1; dx <= 1; ++dx) {
        const int nx = ix + dx, ny = iy + dy;
        if ((dx == 0 && dy == 0) || nx < 0 || ny < 0 || nx >= w || ny >= h || !free_at(nx, ny)) continue;
        if (dx && dy && !(free_at(nx, iy) && free_at(ix, ny))) continue;  // no cutting a corner
        const int next = ny * w + nx;
        const double c = cost[cell] + (dx && dy ? diagonal : 1.0);
        if (c < cost[next]) {
          cost[next] = c;
          came_from[next] = cell;
          frontier.push({c + octile(next), next});
        }
      }
    }
  }
  return {};
}

// Prints the path from start (or the grid's robot pose) to goal, or "no path" and why.
bool plan(const Grid& g, const Point* start_arg, Point goal, bool through_unknown) {
  const nav_grid_t& m = g.msg;
  std::vector<bool> passable(g.cls.size());
  for (size_t k = 0; k < g.cls.size(); ++k)
    passable[k] = g.cls[k] == nav_grid_t::FREE || (through_unknown && g.cls[k] == nav_grid_t::UNKNOWN);
  const char* over = through_unknown ? "free and unknown cells" : "free cells";
  Point start;
  if (start_arg) {
    start = *start_arg;
  } else if (std::isfinite(m.robot_x_m) && std::isfinite(m.robot_y_m)) {
    start = {m.robot_x_m, m.robot_y_m};
  } else {
    std::printf("no path: no start (the grid carries no robot pose); give --start X Y\n");
    return false;
  }
  int ends[2];
  const char* what[2] = {"start", "goal"};
  const Point pts[2] = {start, goal};
  for (int k = 0; k < 2; ++k) {
    const long ix = static_cast<long>(std::floor((pts[k].x - m.x_min_m) / m.resolution_m));
    const long iy = static_cast<long>(std::floor((pts[k].y - m.y_min_m) / m.resolution_m));
    if (ix < 0 || iy < 0 || ix >= m.width || iy >= m.height) {
      std::printf("no path: the %s (%.3f, %.3f) is outside the grid\n", what[k], pts[k].x, pts[k].y);
      return false;
    }
    if (!passable[iy * m.width + ix]) {
      std::printf("no path: the %s (%.3f, %.3f) is not free but %s\n", what[k], pts[k].x, pts[k].y,
                  CLASS_NAMES[g.at(ix, iy)]);
      return false;
    }
    ends[k] = static_cast<int>(iy * m.width + ix);
  }
  const std::vector<int> path = shortest_path(g, passable, ends[0], ends[1]);
  if (path.empty()) {
    std::printf("no path: the goal (%.3f, %.3f) is unreachable from the start (%.3f, %.3f) over %s\n", goal.x, goal.y,
                start.x, start.y, over);
    return false;
  }
  auto centre = [&](int cell) {
    return Point{m.x_min_m + (cell % m.width + 0.5) * m.resolution_m,
                 m.y_min_m + (cell / m.width + 0.5) * m.resolution_m};
  };
  double length = 0.0;
  for (size_t k = 1; k < path.size(); ++k)
    length += std::hypot(path[k] % m.width - path[k - 1] % m.width, path[k] / m.width - path[k - 1] / m.width);
  length *= m.resolution_m;
  const Point first = centre(path.front()), last = centre(path.back());
  std::printf("path %.3f m, %zu cells from (%.3f, %.3f) to (%.3f, %.3f) over %s:\n", length, path.size(), first.x,
              first.y, last.x, last.y, over);
  for (int cell : path) {
    const Point p = centre(cell);
    std::printf("  %.3f %.3f\n", p.x, p.y);
  }
  return true;
}

struct Consumer {
  bool have_start = false, have_goal = false, through_unknown = false;
  Point start{}, goal{};
  int result = -1;  // exit code of the last grid handled; -1 before the first

  void on_message(const lcm::ReceiveBuffer* rbuf, const std::string& channel) {
    Grid g;
    try {
      g = decode_grid(rbuf->data, static_cast<int>(rbuf->data_size));
    } catch (const std::exception& e) {  // a corrupt message is dropped with its reason
      std::fprintf(stderr, "error: %s message dropped: %s\n", channel.c_str(), e.what());
      return;
    }
    if (g.msg.status != nav_grid_t::STATUS_OK && g.msg.status != nav_grid_t::STATUS_NO_POSE) {
      std::printf("refused %s: status %s: %s (an all-unknown grid, nothing to plan on)\n", channel.c_str(),
                  STATUS_NAMES[g.msg.status],
                  g.msg.status_detail.empty() ? "no reason given" : g.msg.status_detail.c_str());
      std::fflush(stdout);
      result = 3;
      return;
    }
    print_summary(g);
    bool ok = !have_goal || plan(g, have_start ? &start : nullptr, goal, through_unknown);
    std::fflush(stdout);
    result = ok ? 0 : 1;
  }
};

void usage(FILE* to) {
  std::fprintf(to,
               "usage: tiltmap-example-nav-grid-consumer [--lcm-url URL] [--channel NAV_GRID] [--goal X Y]\n"
               "                                         [--start X Y] [--through-unknown] [--once] [--version]\n"
               "Reads NAV_GRID, prints a summary of each grid and a shortest 8-connected path over its free\n"
               "cells from the grid's robot pose (or --start) to --goal (m, map frame). --lcm-url defaults to\n"
               "$LCM_DEFAULT_URL. --through-unknown lets the path cross unknown cells (never obstacles or\n"
               "drops). With --once: exit after the first grid; 0 a path (or no --goal), 1 no path, 3 the\n"
               "grid was refused; 2 a bad command line.\n");
}

double number(const char* text) {
  char* end = nullptr;
  const double v = std::strtod(text, &end);
  if (end == text || *end != '\0' || !std::isfinite(v))
    throw std::invalid_argument(std::string("not a number: '") + text + "'");
  return v;
}

}  // namespace

int main(int argc, char** argv) {
  std::string url, channel = "NAV_GRID";
  bool once = false;
  Consumer consumer;
  try {
    for (int k = 1; k < argc; ++k) {
      const std::string a = argv[k];
      auto need = [&](int n) {
        if (k + n >= argc) throw std::invalid_argument(a + " needs " + std::to_string(n) + " value(s)");
      };
      if (a == "--help" || a == "-h") {
        usage(stdout);
        return 0;
      } else if (a == "--version") {
        std::printf("tiltmap-example-nav-grid-consumer %s\n", TILTMAP_VERSION);
        return 0;
      } else if (a == "--once") {
        once = true;
      } else if (a == "--through-unknown") {
        consumer.through_unknown = true;
      } else if (a == "--lcm-url") {
        need(1);
        url = argv[++k];
      } else if (a == "--channel") {
        need(1);
        channel = argv[++k];
      } else if (a == "--goal" || a == "--start") {
        need(2);
        Point p{number(argv[k + 1]), number(argv[k + 2])};
        k += 2;
        (a == "--goal" ? consumer.goal : consumer.start) = p;
        (a == "--goal" ? consumer.have_goal : consumer.have_start) = true;
      } else {
        throw std::invalid_argument("unknown option '" + a + "'");
      }
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "tiltmap-example-nav-grid-consumer: %s\n", e.what());
    usage(stderr);
    return 2;
  }

  lcm::LCM lc(url);  // an empty URL: LCM reads $LCM_DEFAULT_URL
  if (!lc.good()) {
    std::fprintf(stderr, "tiltmap-example-nav-grid-consumer: cannot open LCM (%s)\n",
                 url.empty() ? "$LCM_DEFAULT_URL" : url.c_str());
    return 1;
  }
  // The raw subscription: we decode ourselves, so a message that does not decode gets its line.
  lc.subscribe(channel, &Consumer::on_message, &consumer);
  std::signal(SIGINT, [](int) { g_stop = 1; });
  std::signal(SIGTERM, [](int) { g_stop = 1; });
  while (!g_stop && !(once && consumer.result >= 0)) {
    if (lc.handleTimeout(200) < 0 && !g_stop) {  // a signal interrupting the wait is not a failure
      std::fprintf(stderr, "tiltmap-example-nav-grid-consumer: LCM failed\n");
      return 1;
    }
  }
  return once && consumer.result >= 0 ? consumer.result : 0;
}
