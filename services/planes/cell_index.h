// Blocks by cell: which blocks stand over cell (i, j), and a walk over a Chebyshev neighbourhood.
// Dense over the blocks' bounding box when that is not much larger than the block list; a hash
// map otherwise (a hostile snapshot with cells a billion apart must not allocate a billion).
#pragma once
#include <algorithm>
#include <cstdint>
#include <unordered_map>
#include <vector>

#include "plane_detector.h"

namespace tiltmap::planes {

class CellIndex {
 public:
  explicit CellIndex(const std::vector<Block>& blocks) {
    if (blocks.empty()) return;
    min_i_ = max_i_ = blocks[0].i;
    min_j_ = max_j_ = blocks[0].j;
    for (const Block& b : blocks) {
      min_i_ = std::min(min_i_, b.i); max_i_ = std::max(max_i_, b.i);
      min_j_ = std::min(min_j_, b.j); max_j_ = std::max(max_j_, b.j);
    }
    int64_t ni = int64_t(max_i_) - min_i_ + 1, nj = int64_t(max_j_) - min_j_ + 1;
    dense_ = ni * nj <= std::max<int64_t>(4'000'000, 16 * int64_t(blocks.size()));
    if (dense_) {
      ni_ = static_cast<int>(ni); nj_ = static_cast<int>(nj);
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
