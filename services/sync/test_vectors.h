// Reads the cases of tests/vectors/*.json (one flat object per line) for the gtests.
#pragma once
#include <fstream>
#include <map>
#include <regex>
#include <string>
#include <vector>

namespace tiltmap::sync::testing {

using Case = std::map<std::string, std::vector<double>>;

inline std::string vectors_dir() {
  return "tests/vectors";  // ctest runs the gtests in the repository root (CMakeLists.txt)
}

inline std::vector<Case> load_cases_from(const std::string& path) {
  std::vector<Case> cases;
  std::ifstream in(path);
  std::string line;
  const std::regex kv("\"([a-z_0-9]+)\"\\s*:\\s*(\\[[^\\]]*\\]|[-+0-9.eE]+)");
  const std::regex num("[-+]?[0-9.]+(?:[eE][-+]?[0-9]+)?");
  while (std::getline(in, line)) {
    if (line.find("{\"") == std::string::npos) continue;
    Case c;
    for (auto it = std::sregex_iterator(line.begin(), line.end(), kv); it != std::sregex_iterator(); ++it) {
      const std::string val = (*it)[2];
      std::vector<double> v;
      for (auto jt = std::sregex_iterator(val.begin(), val.end(), num); jt != std::sregex_iterator(); ++jt)
        v.push_back(std::stod(jt->str()));
      c[(*it)[1]] = v;
    }
    if (!c.empty()) cases.push_back(c);
  }
  return cases;
}

inline std::vector<Case> load_cases(const std::string& file) { return load_cases_from(vectors_dir() + "/" + file); }

}  // namespace tiltmap::sync::testing
