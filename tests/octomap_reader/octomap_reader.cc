// tiltmap-octomap-reader MAP.bt [X Y Z]...
//
// A test's independent view of an OctoMap binary tree: liboctomap's own reader
// (AbstractOccupancyOcTree::readBinary into an OcTree), then one `key value` line per figure:
//   resolution R / leaves N / occupied_leaves N / tree_type T
//   query X Y Z STATE P      STATE occupied|free|unknown, P the occupancy probability (-1 unknown)
// Exit 0, or 2 when the file does not read as an OcTree.
#include <octomap/octomap.h>

#include <cstdio>
#include <cstdlib>
#include <string>

int main(int argc, char** argv) {
  if (argc < 2 || (argc - 2) % 3 != 0) {
    std::fprintf(stderr, "usage: tiltmap-octomap-reader MAP.bt [X Y Z]...\n");
    return 2;
  }
  octomap::OcTree tree(0.1);  // readBinary replaces the resolution with the file's
  if (!tree.readBinary(std::string(argv[1]))) {
    std::fprintf(stderr, "tiltmap-octomap-reader: %s does not read as an OcTree\n", argv[1]);
    return 2;
  }
  size_t occupied = 0;
  for (auto it = tree.begin_leafs(), end = tree.end_leafs(); it != end; ++it)
    if (tree.isNodeOccupied(*it)) ++occupied;
  std::printf("resolution %.9g\nleaves %zu\noccupied_leaves %zu\ntree_type %s\n", tree.getResolution(),
              tree.getNumLeafNodes(), occupied, tree.getTreeType().c_str());
  for (int k = 2; k + 2 < argc; k += 3) {
    const double x = std::atof(argv[k]), y = std::atof(argv[k + 1]), z = std::atof(argv[k + 2]);
    const octomap::OcTreeNode* node = tree.search(x, y, z);
    const char* state = node == nullptr ? "unknown" : tree.isNodeOccupied(node) ? "occupied" : "free";
    std::printf("query %.6f %.6f %.6f %s %.6f\n", x, y, z, state, node ? node->getOccupancy() : -1.0);
  }
  return 0;
}
