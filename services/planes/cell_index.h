// Blocks by cell: which blocks stand over cell (i, j), and a walk over a Chebyshev neighbourhood.
// Dense over the blocks' bounding box when that is not much larger than the block list; a hash
// map otherwise (a hostile snapshot with cells a billion apart must not allocate a billion).
#pragma once
#include <algorithm>
#include <cstdint>
#include <unordered_map>
#include <unordered_set>
#include <vector>

#include "plane_detector.h"

namespace tiltmap::planes {

// The bounding box of the cells of n blocks (block_at(k) for k < n), and whether a dense table over
// it is affordable: at most 4 M cells or 16 per block; beyond (a hostile snapshot) the classes below
// hash or search instead.
struct CellBounds {
  int min_i = 0, max_i = -1, min_j = 0, max_j = -1;
  bool dense = true;
  int64_t ni() const { return int64_t(max_i) - min_i + 1; }
  int64_t nj() const { return int64_t(max_j) - min_j + 1; }
  template <class BlockAt>
  static CellBounds of(size_t n, BlockAt&& block_at) {
    CellBounds c;
    if (n == 0) return c;
    c.min_i = c.max_i = block_at(0).i;
    c.min_j = c.max_j = block_at(0).j;
    for (size_t k = 1; k < n; ++k) {
      const Block& b = block_at(k);
      c.min_i = std::min(c.min_i, b.i);
      c.max_i = std::max(c.max_i, b.i);
      c.min_j = std::min(c.min_j, b.j);
      c.max_j = std::max(c.max_j, b.j);
    }
    c.dense = c.ni() * c.nj() <= std::max<int64_t>(4'000'000, 16 * int64_t(n));
    return c;
  }
};

class CellIndex {
 public:
  explicit CellIndex(const std::vector<Block>& blocks) {
    if (blocks.empty()) return;
    const CellBounds box = CellBounds::of(blocks.size(), [&](size_t k) -> const Block& { return blocks[k]; });
    min_i_ = box.min_i;
    max_i_ = box.max_i;
    min_j_ = box.min_j;
    max_j_ = box.max_j;
    const int64_t ni = box.ni(), nj = box.nj();
    dense_ = box.dense;
    if (dense_) {
      ni_ = static_cast<int>(ni);
      nj_ = static_cast<int>(nj);
      start_.assign(size_t(ni * nj) + 1, 0);
      for (const Block& b : blocks) ++start_[cell(b.i, b.j) + 1];
      for (size_t c = 1; c < start_.size(); ++c) start_[c] += start_[c - 1];
      members_.resize(blocks.size());
      std::vector<int> fill(start_.begin(), start_.end() - 1);
      for (size_t k = 0; k < blocks.size(); ++k) members_[fill[cell(blocks[k].i, blocks[k].j)]++] = int(k);
    } else {
      for (size_t k = 0; k < blocks.size(); ++k) sparse_[key(blocks[k].i, blocks[k].j)].push_back(int(k));
    }
  }

  // Calls f(block, di, dj) for every block in the cells within Chebyshev distance r of (i, j).
  template <class F>
  void for_each_near(int i, int j, int r, F&& f) const {
    if (dense_) {
      int64_t i0 = std::max<int64_t>(int64_t(i) - r, min_i_), i1 = std::min<int64_t>(int64_t(i) + r, max_i_);
      int64_t j0 = std::max<int64_t>(int64_t(j) - r, min_j_), j1 = std::min<int64_t>(int64_t(j) + r, max_j_);
      for (int64_t jj = j0; jj <= j1; ++jj)
        for (int64_t ii = i0; ii <= i1; ++ii) {
          size_t c = cell(int(ii), int(jj));
          for (int m = start_[c]; m < start_[c + 1]; ++m) f(members_[m], int(ii - i), int(jj - j));
        }
    } else {
      for (int dj = -r; dj <= r; ++dj)
        for (int di = -r; di <= r; ++di) {
          auto it = sparse_.find(key(int64_t(i) + di, int64_t(j) + dj));
          if (it == sparse_.end()) continue;
          for (int m : it->second) f(m, di, dj);
        }
    }
  }

 private:
  size_t cell(int i, int j) const { return size_t(j - min_j_) * size_t(ni_) + size_t(i - min_i_); }
  static int64_t key(int64_t i, int64_t j) { return (i << 32) ^ (j & 0xffffffffLL); }
  bool dense_ = true;
  int min_i_ = 0, max_i_ = -1, min_j_ = 0, max_j_ = -1, ni_ = 0, nj_ = 0;
  std::vector<int> start_, members_;
  std::unordered_map<int64_t, std::vector<int>> sparse_;
};

}  // namespace tiltmap::planes

namespace tiltmap::planes {

// The blocks that `keep` selects, by cell, laid out row by row: positions sorted by (j, i, block
// index), so the cells i - r .. i + r of a row are one contiguous run of positions.  row() splits
// that run at cell i: {cells < i, cell i, cells > i}.  A dense table over the bounding box finds
// the runs, or, when that would be much larger than the block list (a hostile snapshot), a
// binary search.
class KindGrid {
 public:
  template <class Keep>
  KindGrid(const std::vector<Block>& blocks, Keep&& keep) {
    for (size_t k = 0; k < blocks.size(); ++k)
      if (keep(int(k))) order_.push_back(int(k));
    if (order_.empty()) return;
    const CellBounds box =
        CellBounds::of(order_.size(), [&](size_t k) -> const Block& { return blocks[size_t(order_[k])]; });
    min_i_ = box.min_i;
    max_i_ = box.max_i;
    min_j_ = box.min_j;
    max_j_ = box.max_j;
    const int64_t ni = box.ni(), nj = box.nj();
    dense_ = box.dense;
    if (dense_) {
      ni_ = int(ni);
      start_.assign(size_t(ni * nj) + 1, 0);
      for (int k : order_) ++start_[cell(blocks[k].i, blocks[k].j) + 1];
      for (size_t c = 1; c < start_.size(); ++c) start_[c] += start_[c - 1];
      std::vector<int> fill(start_.begin(), start_.end() - 1), sorted(order_.size());
      for (int k : order_) sorted[size_t(fill[cell(blocks[k].i, blocks[k].j)]++)] = k;  // stable: by k in a cell
      order_.swap(sorted);
    } else {
      std::stable_sort(order_.begin(), order_.end(), [&](int a, int b) {
        return blocks[a].j != blocks[b].j ? blocks[a].j < blocks[b].j : blocks[a].i < blocks[b].i;
      });
      keys_.reserve(order_.size());
      for (int k : order_) keys_.push_back({blocks[k].j, blocks[k].i});
    }
  }
  const std::vector<int>& order() const { return order_; }
  // The first position at or after cell (i, j) in (j, i) order.
  int first_at(int64_t i, int64_t j) const {
    if (order_.empty()) return 0;
    if (dense_) {
      if (j < min_j_) return 0;
      if (j > max_j_) return int(order_.size());
      if (i > max_i_) return j == max_j_ ? int(order_.size()) : start_[cell(min_i_, int(j) + 1)];
      return start_[cell(int(std::max<int64_t>(i, min_i_)), int(j))];
    }
    const std::pair<int64_t, int64_t> key(j, i);
    return int(std::lower_bound(keys_.begin(), keys_.end(), key,
                                [](const std::pair<int32_t, int32_t>& a, const std::pair<int64_t, int64_t>& b) {
                                  return a.first != b.first ? a.first < b.first : a.second < b.second;
                                }) -
               keys_.begin());
  }
  // f(dj, cut) for the rows j + dj (dj = -r .. r, ascending) that can hold blocks, cut as row() gives.
  template <class F>
  void rows(int i, int j, int r, F&& f) const {
    if (order_.empty()) return;
    if (!dense_ || i < min_i_ || i > max_i_) {
      for (int dj = -r; dj <= r; ++dj) {
        int cut[4];
        row(int64_t(j) + dj, i, r, cut);
        f(dj, cut);
      }
      return;
    }
    const int64_t i0 = std::max<int64_t>(int64_t(i) - r, min_i_), i1 = std::min<int64_t>(int64_t(i) + r, max_i_);
    const int64_t j0 = std::max<int64_t>(int64_t(j) - r, min_j_), j1 = std::min<int64_t>(int64_t(j) + r, max_j_);
    for (int64_t jj = j0; jj <= j1; ++jj) {
      const int* row_start = start_.data() + (jj - min_j_) * int64_t(ni_) - min_i_;
      int cut[4] = {row_start[i0], row_start[i], row_start[i + 1], row_start[i1 + 1]};
      f(int(jj - j), cut);
    }
  }
  // cut = {first of cells i - r .., first of cell i, first of cells i + 1 .., end of cell i + r} in row jj.
  void row(int64_t jj, int64_t i, int r, int cut[4]) const {
    cut[0] = first_at(i - r, jj);
    cut[1] = first_at(i, jj);
    cut[2] = first_at(i + 1, jj);
    cut[3] = first_at(i + r + 1, jj);
  }

 private:
  size_t cell(int i, int j) const { return size_t(j - min_j_) * size_t(ni_) + size_t(i - min_i_); }
  std::vector<int> order_;
  bool dense_ = true;
  int min_i_ = 0, max_i_ = -1, min_j_ = 0, max_j_ = -1, ni_ = 0;
  std::vector<int> start_;
  std::vector<std::pair<int32_t, int32_t>> keys_;
};

// A set of cells: a dense bitmap over the blocks' bounding box when that is small, else a hash set.
class CellSet {
 public:
  explicit CellSet(const std::vector<Block>& blocks) {
    if (blocks.empty()) return;
    const CellBounds box = CellBounds::of(blocks.size(), [&](size_t k) -> const Block& { return blocks[k]; });
    min_i_ = box.min_i;
    max_i_ = box.max_i;
    min_j_ = box.min_j;
    max_j_ = box.max_j;
    dense_ = box.dense;
    if (dense_) {
      ni_ = box.ni();
      bits_.assign(size_t(box.ni() * box.nj()), 0);
    }
  }
  void insert(int64_t i, int64_t j) {
    if (dense_) {
      if (!inside(i, j)) return;
      char& b = bits_[index(i, j)];
      if (!b) {
        b = 1;
        marked_.push_back(index(i, j));
      }
    } else {
      sparse_.insert(key(i, j));
    }
  }
  bool contains(int64_t i, int64_t j) const {
    if (dense_) return inside(i, j) && bits_[index(i, j)];
    return sparse_.count(key(i, j)) > 0;
  }
  void clear() {
    for (size_t c : marked_) bits_[c] = 0;
    marked_.clear();
    sparse_.clear();
  }

 private:
  bool inside(int64_t i, int64_t j) const { return i >= min_i_ && i <= max_i_ && j >= min_j_ && j <= max_j_; }
  size_t index(int64_t i, int64_t j) const { return size_t(j - min_j_) * size_t(ni_) + size_t(i - min_i_); }
  static int64_t key(int64_t i, int64_t j) { return (i << 32) ^ (j & 0xffffffffLL); }
  bool dense_ = true;
  int min_i_ = 0, max_i_ = -1, min_j_ = 0, max_j_ = -1;
  int64_t ni_ = 0;
  std::vector<char> bits_;
  std::vector<size_t> marked_;
  std::unordered_set<int64_t> sparse_;
};

}  // namespace tiltmap::planes
