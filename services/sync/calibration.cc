#include "calibration.h"

#include <Eigen/Geometry>
#include <cctype>
#include <cmath>
#include <cstdlib>
#include <fstream>
#include <map>
#include <set>
#include <sstream>
#include <vector>

namespace tiltmap::sync {
namespace {

constexpr double kDeg = M_PI / 180;

// A small strict JSON reader: what a calibration file can hold (objects, arrays, numbers,
// strings, true/false/null), nothing more, with bounded depth.
struct Json {
  enum Kind { kNull, kBool, kNumber, kString, kArray, kObject } kind = kNull;
  double number = 0;
  std::string text;
  std::vector<Json> items;
  std::map<std::string, Json> fields;
};

class Parser {
 public:
  Parser(const std::string& s, const std::string& origin) : s_(s), origin_(origin) {}
  Json document() {
    Json v = value(0);
    skip();
    if (i_ != s_.size()) fail("unexpected text after the JSON value");
    return v;
  }

 private:
  const std::string& s_;
  const std::string& origin_;
  size_t i_ = 0;

  [[noreturn]] void fail(const std::string& why) const {
    throw CalibrationError("calibration " + origin_ + ": not valid JSON: " + why + " at character " +
                           std::to_string(i_));
  }
  void skip() {
    while (i_ < s_.size() && (s_[i_] == ' ' || s_[i_] == '\n' || s_[i_] == '\r' || s_[i_] == '\t')) ++i_;
  }
  bool literal(const char* w) {
    const std::string word(w);
    if (s_.compare(i_, word.size(), word) != 0) return false;
    i_ += word.size();
    return true;
  }
  Json value(int depth) {
    if (depth > 16) fail("nested too deeply");
    skip();
    if (i_ >= s_.size()) fail("unexpected end");
    Json v;
    const char c = s_[i_];
    if (c == '{') {
      v.kind = Json::kObject;
      ++i_;
      skip();
      if (i_ < s_.size() && s_[i_] == '}') {
        ++i_;
        return v;
      }
      for (;;) {
        skip();
        if (i_ >= s_.size() || s_[i_] != '"') fail("expected a key");
        const std::string key = string();
        skip();
        if (i_ >= s_.size() || s_[i_] != ':') fail("expected ':'");
        ++i_;
        if (v.fields.count(key)) fail("duplicate key '" + key + "'");
        v.fields[key] = value(depth + 1);
        skip();
        if (i_ < s_.size() && s_[i_] == ',') {
          ++i_;
          continue;
        }
        if (i_ < s_.size() && s_[i_] == '}') {
          ++i_;
          return v;
        }
        fail("expected ',' or '}'");
      }
    }
    if (c == '[') {
      v.kind = Json::kArray;
      ++i_;
      skip();
      if (i_ < s_.size() && s_[i_] == ']') {
        ++i_;
        return v;
      }
      for (;;) {
        v.items.push_back(value(depth + 1));
        skip();
        if (i_ < s_.size() && s_[i_] == ',') {
          ++i_;
          continue;
        }
        if (i_ < s_.size() && s_[i_] == ']') {
          ++i_;
          return v;
        }
        fail("expected ',' or ']'");
      }
    }
    if (c == '"') {
      v.kind = Json::kString;
      v.text = string();
      return v;
    }
    if (literal("true")) {
      v.kind = Json::kBool;
      v.number = 1;
      return v;
    }
    if (literal("false")) {
      v.kind = Json::kBool;
      return v;
    }
    if (literal("null")) return v;
    // a number, as JSON writes it (no NaN, no Infinity)
    const size_t start = i_;
    if (i_ < s_.size() && s_[i_] == '-') ++i_;
    while (i_ < s_.size() && (std::isdigit(static_cast<unsigned char>(s_[i_])) || s_[i_] == '.' || s_[i_] == 'e' ||
                              s_[i_] == 'E' || s_[i_] == '+' || s_[i_] == '-'))
      ++i_;
    if (i_ == start) fail(std::string("unexpected '") + c + "'");
    const std::string num = s_.substr(start, i_ - start);
    char* end = nullptr;
    v.kind = Json::kNumber;
    v.number = std::strtod(num.c_str(), &end);
    if (end != num.c_str() + num.size()) fail("bad number '" + num + "'");
    return v;
  }
  std::string string() {
    ++i_;  // the opening quote
    std::string out;
    while (i_ < s_.size() && s_[i_] != '"') {
      if (s_[i_] == '\\') {
        if (++i_ >= s_.size()) break;
        const char e = s_[i_];
        if (e == 'u') {
          i_ += 4;  // kept as '?': no key or value read here needs it
          out += '?';
        } else {
          out += e == 'n' ? '\n' : e == 't' ? '\t' : e == 'r' ? '\r' : e == 'b' ? '\b' : e == 'f' ? '\f' : e;
        }
        ++i_;
      } else {
        out += s_[i_++];
      }
    }
    if (i_ >= s_.size()) fail("unterminated string");
    ++i_;
    return out;
  }
};

// The limits beyond which a value is not a mounting error but a wrong file (docs/calibration.md).
struct Field {
  int n;         // 1 or 3 components
  double limit;  // in the file's unit
  const char* unit;
};
const std::map<std::string, Field>& fields() {
  static const std::map<std::string, Field> f = {
      {"laser_offset_mm", {3, 50.0, "mm"}},         {"laser_rpy_deg", {3, 5.0, "deg"}},
      {"tilt_zero_deg", {1, 5.0, "deg"}},           {"pan_zero_deg", {1, 5.0, "deg"}},
      {"effective_tilt_zero_deg", {1, 5.0, "deg"}}, {"laser_time_offset_ms", {1, 100.0, "ms"}}};
  return f;
}
// Keys the file may carry besides the fields: what tiltmap calibrate writes for people.
const std::set<std::string> kInformational = {"undetermined", "figures", "notes", "source"};

std::string fmt(double v) {
  std::ostringstream o;
  o << v;
  return o.str();
}

}  // namespace

Calibration parse_calibration(const std::string& text, const std::string& origin) {
  const Json doc = Parser(text, origin).document();
  auto fail = [&](const std::string& why) { throw CalibrationError("calibration " + origin + ": " + why); };
  if (doc.kind != Json::kObject) fail("the top level must be an object");
  std::map<std::string, std::vector<double>> values;
  for (const auto& [key, entry] : doc.fields) {
    const auto f = fields().find(key);
    if (f == fields().end()) {
      if (kInformational.count(key)) continue;
      fail("unknown key '" + key +
           "' (known: laser_offset_mm, laser_rpy_deg, tilt_zero_deg, pan_zero_deg, "
           "effective_tilt_zero_deg, laser_time_offset_ms, and undetermined, figures, notes, source)");
    }
    if (entry.kind != Json::kObject || !entry.fields.count("value")) fail(key + " must be an object with a \"value\"");
    const Json& v = entry.fields.at("value");
    std::vector<double> got;
    if (f->second.n == 1 && v.kind == Json::kNumber) {
      got.push_back(v.number);
    } else if (f->second.n == 3 && v.kind == Json::kArray && v.items.size() == 3) {
      for (const Json& x : v.items) {
        if (x.kind != Json::kNumber) fail(key + ".value must be a list of 3 numbers");
        got.push_back(x.number);
      }
    } else {
      fail(key + ".value must be " + (f->second.n == 1 ? "a number" : "a list of 3 numbers"));
    }
    for (double x : got) {
      if (!std::isfinite(x)) fail(key + ".value is not finite");
      if (std::fabs(x) > f->second.limit)
        fail(key + " = " + fmt(x) + " " + f->second.unit + " is beyond ±" + fmt(f->second.limit) + " " +
             f->second.unit + ": not a mounting error but a wrong file or a wrong mount description");
    }
    values[key] = got;
  }
  auto get = [&](const char* key, int k) { return values.count(key) ? values[key][k] : 0.0; };
  Calibration cal;
  cal.offset = Eigen::Vector3d(get("laser_offset_mm", 0), get("laser_offset_mm", 1), get("laser_offset_mm", 2)) * 1e-3;
  const double roll = get("laser_rpy_deg", 0) * kDeg, pitch = get("laser_rpy_deg", 1) * kDeg,
               yaw = get("laser_rpy_deg", 2) * kDeg;
  cal.rpy = Eigen::Vector3d(roll, pitch, yaw);
  if (roll != 0 || pitch != 0 || yaw != 0)
    cal.rotation =
        (Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitZ()) * Eigen::AngleAxisd(pitch, Eigen::Vector3d::UnitY()) *
         Eigen::AngleAxisd(roll, Eigen::Vector3d::UnitX()))
            .toRotationMatrix();
  cal.tilt_zero = (get("tilt_zero_deg", 0) + get("effective_tilt_zero_deg", 0)) * kDeg;
  cal.pan_zero = get("pan_zero_deg", 0) * kDeg;
  cal.time_offset_s = get("laser_time_offset_ms", 0) * 1e-3;
  cal.source = origin;
  return cal;
}

Calibration load_calibration(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw CalibrationError("calibration " + path + ": cannot read it");
  std::ostringstream buf;
  buf << in.rdbuf();
  if (buf.str().size() > (1u << 20)) throw CalibrationError("calibration " + path + ": larger than 1 MiB");
  return parse_calibration(buf.str(), path);
}

std::string Calibration::describe() const {
  if (source.empty()) return "none";
  std::ostringstream o;
  o << source << " (offset " << offset.x() * 1e3 << ", " << offset.y() * 1e3 << ", " << offset.z() * 1e3
    << " mm; roll/pitch/yaw " << rpy[0] / kDeg << ", " << rpy[1] / kDeg << ", " << rpy[2] / kDeg << " deg; tilt zero "
    << tilt_zero / kDeg << " deg; pan zero " << pan_zero / kDeg << " deg; time offset " << time_offset_s * 1e3
    << " ms)";
  return o.str();
}

}  // namespace tiltmap::sync
