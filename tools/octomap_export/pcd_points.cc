#include "pcd_points.h"

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <map>
#include <sstream>

#if !defined(__BYTE_ORDER__) || __BYTE_ORDER__ != __ORDER_LITTLE_ENDIAN__
#error "PCD binary data is read as little-endian: this reader needs a little-endian host"
#endif

namespace tiltmap {
namespace {

constexpr size_t kMaxHeaderBytes = 1 << 16;  // a PCD header is a dozen short lines
const char* const kColumns[6] = {"x", "y", "z", "vp_x", "vp_y", "vp_z"};

struct Field {
  std::string name;
  int size = 0;       // bytes of one value
  char type = 0;      // F, I or U
  int count = 1;      // values per point
  size_t offset = 0;  // bytes from the start of a binary record; index of the first value in ASCII
};

std::vector<std::string> split(const std::string& line) {
  std::vector<std::string> out;
  std::istringstream in(line);
  std::string word;
  while (in >> word) out.push_back(word);
  return out;
}

// A word of the file as it may appear in a message: non-printable bytes as '?', at most 40 of them.
std::string shown(const std::string& word) {
  std::string out = word.substr(0, 40);
  for (char& c : out)
    if (!std::isprint(static_cast<unsigned char>(c))) c = '?';
  return word.size() > 40 ? out + "..." : out;
}

std::string joined(const std::vector<std::string>& words) {
  std::string out;
  for (const auto& w : words) out += (out.empty() ? "" : " ") + shown(w);
  return out;
}

std::string upper(std::string s) {
  for (char& c : s) c = static_cast<char>(std::toupper(static_cast<unsigned char>(c)));
  return s;
}

// A whole decimal integer in [lo, hi], or a PcdError naming the header key.
long long to_int(const std::string& word, const std::string& key, long long lo, long long hi, const std::string& name) {
  errno = 0;
  char* end = nullptr;
  const long long v = std::strtoll(word.c_str(), &end, 10);
  if (word.empty() || *end != '\0' || errno == ERANGE || v < lo || v > hi)
    throw PcdError(name + ": bad " + key + " value '" + shown(word) + "'");
  return v;
}

double value_at(const char* p, const Field& f) {
  if (f.size == 4) {
    float v;
    std::memcpy(&v, p, 4);
    return v;
  }
  double v;
  std::memcpy(&v, p, 8);
  return v;
}

}  // namespace

std::vector<PointWithViewpoint> read_pcd_with_viewpoints(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw PcdError(path + ": cannot open: " + std::strerror(errno));
  std::ostringstream bytes;
  bytes << in.rdbuf();
  if (in.bad()) throw PcdError(path + ": read error");
  return parse_pcd_with_viewpoints(bytes.str(), path);
}

std::vector<PointWithViewpoint> parse_pcd_with_viewpoints(const std::string& data, const std::string& name) {
  // --- header: KEY value... lines up to and including DATA
  std::map<std::string, std::vector<std::string>> header;
  size_t pos = 0;
  bool have_data = false;
  while (!have_data) {
    const size_t end = data.find('\n', pos);
    if (end == std::string::npos || end > kMaxHeaderBytes)
      throw PcdError(name + ": not a PCD file (no DATA line ends the header)");
    std::string line = data.substr(pos, end - pos);
    pos = end + 1;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    const auto words = split(line);
    if (words.empty() || words[0][0] == '#') continue;
    const std::string key = upper(words[0]);
    if (header.count(key)) throw PcdError(name + ": header key " + shown(key) + " given twice");
    header[key] = std::vector<std::string>(words.begin() + 1, words.end());
    have_data = key == "DATA";
  }
  for (const char* key : {"FIELDS", "SIZE", "TYPE"})
    if (!header.count(key) || header[key].empty()) throw PcdError(name + ": header has no " + key + " line");
  const auto& names = header["FIELDS"];
  const auto& sizes = header["SIZE"];
  const auto& types = header["TYPE"];
  const std::vector<std::string> counts =
      header.count("COUNT") ? header["COUNT"] : std::vector<std::string>(names.size(), "1");
  if (sizes.size() != names.size() || types.size() != names.size() || counts.size() != names.size())
    throw PcdError(name + ": FIELDS, SIZE, TYPE and COUNT name different numbers of fields");

  std::vector<Field> fields(names.size());
  size_t record = 0, values = 0;
  for (size_t k = 0; k < names.size(); ++k) {
    Field& f = fields[k];
    f.name = names[k];
    f.size = static_cast<int>(to_int(sizes[k], "SIZE", 1, 8, name));
    f.type = upper(types[k]).size() == 1 ? upper(types[k])[0] : '?';
    f.count = static_cast<int>(to_int(counts[k], "COUNT", 1, 1 << 20, name));
    const bool ok = (f.type == 'F' && (f.size == 4 || f.size == 8)) ||
                    ((f.type == 'I' || f.type == 'U') && (f.size == 1 || f.size == 2 || f.size == 4 || f.size == 8));
    if (!ok)
      throw PcdError(name + ": field '" + shown(f.name) + "' has an invalid TYPE " + shown(types[k]) + " / SIZE " +
                     shown(sizes[k]));
    f.offset = record;
    record += static_cast<size_t>(f.size) * f.count;
    values += f.count;
  }
  // the six columns, by name
  const Field* col[6];
  for (int c = 0; c < 6; ++c) {
    const auto it = std::find_if(fields.begin(), fields.end(), [&](const Field& f) { return f.name == kColumns[c]; });
    if (it == fields.end())
      throw PcdError(name + ": no '" + kColumns[c] + "' field (needs x y z vp_x vp_y vp_z; has " + joined(names) + ")");
    if (std::find_if(it + 1, fields.end(), [&](const Field& f) { return f.name == kColumns[c]; }) != fields.end())
      throw PcdError(name + ": field '" + kColumns[c] + "' given twice");
    if (it->type != 'F' || it->count != 1)
      throw PcdError(name + ": field '" + kColumns[c] + "' must be one float (TYPE F, COUNT 1)");
    col[c] = &*it;
  }

  // --- point count: POINTS, or WIDTH x HEIGHT; both when both are given
  const long long kMaxPoints = 1LL << 40;
  long long npoints = -1;
  if (header.count("WIDTH")) {
    if (header["WIDTH"].size() != 1) throw PcdError(name + ": WIDTH takes one value");
    long long height = 1;
    if (header.count("HEIGHT")) {
      if (header["HEIGHT"].size() != 1) throw PcdError(name + ": HEIGHT takes one value");
      height = to_int(header["HEIGHT"][0], "HEIGHT", 0, kMaxPoints, name);
    }
    const long long width = to_int(header["WIDTH"][0], "WIDTH", 0, kMaxPoints, name);
    if (height != 0 && width > kMaxPoints / height) throw PcdError(name + ": WIDTH x HEIGHT too large");
    npoints = width * height;
  }
  if (header.count("POINTS")) {
    if (header["POINTS"].size() != 1) throw PcdError(name + ": POINTS takes one value");
    const long long p = to_int(header["POINTS"][0], "POINTS", 0, kMaxPoints, name);
    if (npoints >= 0 && p != npoints)
      throw PcdError(name + ": POINTS " + std::to_string(p) + " disagrees with WIDTH x HEIGHT " +
                     std::to_string(npoints));
    npoints = p;
  }
  if (npoints < 0) throw PcdError(name + ": header has neither POINTS nor WIDTH");
  if (header["DATA"].size() != 1) throw PcdError(name + ": DATA takes one value");
  const std::string mode = header["DATA"][0];

  std::vector<PointWithViewpoint> out;
  const size_t n = static_cast<size_t>(npoints);
  if (mode == "binary") {
    const size_t avail = data.size() - pos;
    if (n > 0 && (record == 0 || n > avail / record))
      throw PcdError(name + ": truncated binary data: " + std::to_string(avail) + " bytes for " + std::to_string(n) +
                     " points of " + std::to_string(record) + " bytes");
    out.resize(n);
    const char* base = data.data() + pos;
    for (size_t k = 0; k < n; ++k) {
      const char* r = base + k * record;
      double v[6];
      for (int c = 0; c < 6; ++c) v[c] = value_at(r + col[c]->offset, *col[c]);
      out[k] = {v[0], v[1], v[2], v[3], v[4], v[5]};
    }
  } else if (mode == "ascii") {
    // one point per line, its values in field order (a field of COUNT c takes c values)
    size_t index[6];
    {
      size_t at = 0;
      for (const auto& f : fields) {
        for (int c = 0; c < 6; ++c)
          if (&f == col[c]) index[c] = at;
        at += f.count;
      }
    }
    out.reserve(std::min(n, data.size() / 2));
    size_t line_no = 0;
    while (pos < data.size()) {
      size_t end = data.find('\n', pos);
      if (end == std::string::npos) end = data.size();
      const auto words = split(data.substr(pos, end - pos));
      pos = end + 1;
      if (words.empty()) continue;
      ++line_no;
      if (out.size() == n) throw PcdError(name + ": more ASCII data lines than the " + std::to_string(n) + " POINTS");
      if (words.size() != values)
        throw PcdError(name + ": ASCII point " + std::to_string(out.size()) + " has " + std::to_string(words.size()) +
                       " values, the fields need " + std::to_string(values));
      double v[6];
      for (int c = 0; c < 6; ++c) {
        const std::string& w = words[index[c]];
        char* e = nullptr;
        v[c] = std::strtod(w.c_str(), &e);
        if (*e != '\0')
          throw PcdError(name + ": ASCII point " + std::to_string(out.size()) + ": '" + shown(w) + "' is not a number");
      }
      out.push_back({v[0], v[1], v[2], v[3], v[4], v[5]});
    }
    if (out.size() != n)
      throw PcdError(name + ": truncated ASCII data: " + std::to_string(out.size()) + " of " + std::to_string(n) +
                     " points");
  } else if (mode == "binary_compressed") {
    throw PcdError(name +
                   ": DATA binary_compressed is not supported here "
                   "(pcl_convert_pcd_ascii_binary IN OUT 1 makes it binary)");
  } else {
    throw PcdError(name + ": unknown DATA mode '" + shown(mode) + "' (ascii or binary)");
  }
  for (size_t k = 0; k < out.size(); ++k) {
    const auto& p = out[k];
    if (!(std::isfinite(p.x) && std::isfinite(p.y) && std::isfinite(p.z) && std::isfinite(p.vx) &&
          std::isfinite(p.vy) && std::isfinite(p.vz)))
      throw PcdError(name + ": point " + std::to_string(k) +
                     " has a non-finite coordinate or viewpoint "
                     "(NaN/inf points cannot be rays)");
  }
  return out;
}

}  // namespace tiltmap
