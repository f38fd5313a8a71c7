// Exact 2D grid traversal of a segment (Amanatides & Woo 1987, "A fast voxel traversal algorithm"):
// every cell the segment o->p crosses, in order from o's cell to p's cell, none skipped, with the
// segment parameter interval [t_enter, t_exit] (0 at o, 1 at p) spent inside it.
#pragma once
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <limits>

namespace tiltmap::mls {

// Coordinates are in cell units (world / cell_size, relative to the grid origin).  `visit(i, j,
// t_enter, t_exit)` returns false to stop early.  Returns the number of cells visited.  A corner
// crossed exactly is passed through one of its two side cells with a zero-length interval, so
// the visited cells always form a 4-connected chain of |di| + |dj| + 1 cells.
template <class Visit>
int64_t traverse_cells(double ox, double oy, double px, double py, Visit&& visit) {
  int64_t i = static_cast<int64_t>(std::floor(ox));
  int64_t j = static_cast<int64_t>(std::floor(oy));
  const int64_t ie = static_cast<int64_t>(std::floor(px));
  const int64_t je = static_cast<int64_t>(std::floor(py));
  const double dx = px - ox, dy = py - oy;
  const double inf = std::numeric_limits<double>::infinity();
  const int step_i = dx > 0 ? 1 : -1;
  const int step_j = dy > 0 ? 1 : -1;
  const double delta_i = dx != 0 ? 1.0 / std::fabs(dx) : inf;
  const double delta_j = dy != 0 ? 1.0 / std::fabs(dy) : inf;
  double next_i = dx > 0   ? (static_cast<double>(i) + 1 - ox) * delta_i
                  : dx < 0 ? (ox - static_cast<double>(i)) * delta_i
                           : inf;
  double next_j = dy > 0   ? (static_cast<double>(j) + 1 - oy) * delta_j
                  : dy < 0 ? (oy - static_cast<double>(j)) * delta_j
                           : inf;
  const int64_t n = std::llabs(ie - i) + std::llabs(je - j);
  double t_enter = 0.0;
  for (int64_t k = 0;; ++k) {
    if (k == n) {
      visit(i, j, t_enter, 1.0);
      return k + 1;
    }
    // Which side is left first; once a coordinate has reached p's cell only the other may move,
    // so rounding can never walk past the end cell.
    bool along_i = (i == ie) ? false : (j == je) ? true : next_i <= next_j;
    double t_exit = along_i ? next_i : next_j;
    if (t_exit > 1.0) t_exit = 1.0;
    if (t_exit < t_enter) t_exit = t_enter;
    if (!visit(i, j, t_enter, t_exit)) return k + 1;
    t_enter = t_exit;
    if (along_i) {
      i += step_i;
      next_i += delta_i;
    } else {
      j += step_j;
      next_j += delta_j;
    }
  }
}

}  // namespace tiltmap::mls
