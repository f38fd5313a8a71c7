#include "tiltmap/config.h"

#include <toml++/toml.h>

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <iomanip>
#include <limits>
#include <mutex>
#include <sstream>

namespace tiltmap {

// Every key a service has declared (read, tested with has(), or declare()d) and the default it
// declared first.  Shared by the copies of one Config: a service reads some keys on the Config its
// main() holds and some on the Service's copy, and the check must see them all.
struct Config::Known {
  std::mutex mutex;
  std::map<std::string, std::string> defaults;  // key -> default as text
};

namespace {

void flatten(const toml::table& table, const std::string& prefix, std::map<std::string, std::string>& out) {
  for (auto&& [key, node] : table) {
    std::string name = prefix.empty() ? std::string(key.str()) : prefix + "." + std::string(key.str());
    if (auto* sub = node.as_table()) {
      flatten(*sub, name, out);
    } else {
      std::ostringstream text;
      node.visit([&](auto&& v) { text << toml::toml_formatter{v, toml::format_flags::none}; });
      out[name] = text.str();
    }
  }
}

// Parses one value written in TOML syntax.
toml::table parse_value(const std::string& key, const std::string& text) {
  try {
    return toml::parse("v = " + text);
  } catch (const toml::parse_error&) {
    // A bare word (--set name=planes) is taken as a string.
    try {
      toml::table t;
      t.insert("v", text);
      return t;
    } catch (...) {
      throw ConfigError("config: cannot parse value of '" + key + "': " + text);
    }
  }
}

std::string number_text(double v) {
  std::ostringstream o;
  o << std::setprecision(std::numeric_limits<double>::max_digits10 - 2) << v;
  return o.str();
}

std::string quoted(const std::string& s) {
  std::string out = "\"";
  for (char c : s) {
    if (c == '"' || c == '\\') out += '\\';
    out += c;
  }
  return out + "\"";
}

// Edit distance, for "did you mean" (keys are short: the quadratic table is nothing).
size_t distance(const std::string& a, const std::string& b) {
  std::vector<size_t> row(b.size() + 1);
  for (size_t j = 0; j <= b.size(); ++j) row[j] = j;
  for (size_t i = 1; i <= a.size(); ++i) {
    size_t diag = row[0];
    row[0] = i;
    for (size_t j = 1; j <= b.size(); ++j) {
      size_t up = row[j];
      row[j] = std::min({row[j] + 1, row[j - 1] + 1, diag + (a[i - 1] == b[j - 1] ? 0 : 1)});
      diag = up;
    }
  }
  return row[b.size()];
}

// Where a value came from, as a phrase: "in sync.toml", "on the command line (--set k=v)".
std::string where(const std::string& origin) {
  return origin.rfind("--", 0) == 0 ? "on the command line (" + origin + ")" : "in " + origin;
}

std::string base_name(const char* path) {
  std::string p = path ? path : "";
  auto slash = p.rfind('/');
  return slash == std::string::npos ? p : p.substr(slash + 1);
}

}  // namespace

Config::Config() : known_(std::make_shared<Known>()) {}

void Config::load_toml(const std::string& text, const std::string& origin) {
  std::map<std::string, std::string> flat;
  try {
    toml::table table = toml::parse(text, origin);
    flatten(table, "", flat);
  } catch (const toml::parse_error& e) {
    std::ostringstream msg;
    msg << "config: " << origin << ":" << e.source().begin.line << ": " << e.description();
    throw ConfigError(msg.str());
  }
  for (auto& [key, value] : flat) values_[key] = Value{value, origin};
}

Config Config::from_toml_text(const std::string& text, const std::string& origin) {
  Config c;
  c.load_toml(text, origin);
  return c;
}

Config Config::from_args(int argc, char** argv) {
  Config c;
  if (argc > 0) c.program_ = base_name(argv[0]);
  struct Override {
    std::string key, value, origin;
  };
  std::vector<Override> overrides;
  for (int k = 1; k < argc; ++k) {
    std::string arg = argv[k];
    if (arg == "--help" || arg == "-h") {
      c.help_ = true;
    } else if (arg == "--version") {
      std::printf("%s %s\n", c.program_.c_str(), project_version());
      std::fflush(stdout);
      std::exit(0);
    } else if (arg == "--config" && k + 1 < argc) {
      std::ifstream in(argv[++k]);
      if (!in) throw ConfigError(std::string("config: cannot read ") + argv[k]);
      std::stringstream buf;
      buf << in.rdbuf();
      c.load_toml(buf.str(), argv[k]);
    } else if (arg == "--set" && k + 1 < argc) {
      std::string kv = argv[++k];
      auto eq = kv.find('=');
      if (eq == std::string::npos) throw ConfigError("config: --set wants key=value, got " + kv);
      overrides.push_back({kv.substr(0, eq), kv.substr(eq + 1), "--set " + kv});
    } else if (arg.rfind("--", 0) == 0 && arg.size() > 2) {
      std::string body = arg.substr(2);
      auto eq = body.find('=');
      if (eq != std::string::npos) {
        overrides.push_back({body.substr(0, eq), body.substr(eq + 1), arg});
      } else if (k + 1 < argc && std::string(argv[k + 1]).rfind("--", 0) != 0) {
        std::string value = argv[++k];
        overrides.push_back({body, value, arg + " " + value});
      } else {
        overrides.push_back({body, "true", arg});
      }
    } else {
      c.positional_.push_back(arg);
    }
  }
  // Overrides win over the file whatever their order on the command line.
  for (auto& o : overrides) c.set(o.key, o.value, o.origin);
  return c;
}

void Config::set(const std::string& key, const std::string& toml_value, const std::string& origin) {
  toml::table t = parse_value(key, toml_value);
  std::ostringstream text;
  t["v"].visit([&](auto&& v) { text << toml::toml_formatter{v, toml::format_flags::none}; });
  values_[key] = Value{text.str(), origin.empty() ? "--set " + key + "=" + toml_value : origin};
}

void Config::note(const std::string& key, const std::string& default_text) const {
  std::lock_guard<std::mutex> lock(known_->mutex);
  known_->defaults.emplace(key, default_text);  // the first declaration stays
}

void Config::declare(const std::string& key, const std::string& default_text) const { note(key, default_text); }

bool Config::has(const std::string& key) const {
  note(key, "(unset)");
  return values_.count(key) > 0;
}

namespace {
toml::table reparse(const std::string& key, const std::string& text) { return toml::parse("v = " + text, key); }
}  // namespace

double Config::get_double(const std::string& key, double fallback) const {
  note(key, number_text(fallback));
  auto it = values_.find(key);
  if (it == values_.end()) return fallback;
  auto t = reparse(key, it->second.text);
  if (auto v = t["v"].value<double>()) return *v;
  throw ConfigError("config: '" + key + "' must be a number, got " + it->second.text + " " + where(it->second.origin));
}

int64_t Config::get_int(const std::string& key, int64_t fallback) const {
  note(key, std::to_string(fallback));
  auto it = values_.find(key);
  if (it == values_.end()) return fallback;
  auto t = reparse(key, it->second.text);
  if (auto v = t["v"].as_integer()) return v->get();
  throw ConfigError("config: '" + key + "' must be an integer, got " + it->second.text + " " +
                    where(it->second.origin));
}

bool Config::get_bool(const std::string& key, bool fallback) const {
  note(key, fallback ? "true" : "false");
  auto it = values_.find(key);
  if (it == values_.end()) return fallback;
  auto t = reparse(key, it->second.text);
  if (auto v = t["v"].as_boolean()) return v->get();
  throw ConfigError("config: '" + key + "' must be true or false, got " + it->second.text + " " +
                    where(it->second.origin));
}

std::string Config::get_string(const std::string& key, const std::string& fallback) const {
  note(key, quoted(fallback));
  auto it = values_.find(key);
  if (it == values_.end()) return fallback;
  auto t = reparse(key, it->second.text);
  if (auto v = t["v"].as_string()) return v->get();
  throw ConfigError("config: '" + key + "' must be a string, got " + it->second.text + " " + where(it->second.origin));
}

std::vector<double> Config::get_doubles(const std::string& key, const std::vector<double>& fallback) const {
  std::string text = "[";
  for (size_t k = 0; k < fallback.size(); ++k) text += (k ? ", " : "") + number_text(fallback[k]);
  note(key, text + "]");
  auto it = values_.find(key);
  if (it == values_.end()) return fallback;
  auto t = reparse(key, it->second.text);
  const std::string bad =
      "config: '" + key + "' must be an array of numbers, got " + it->second.text + " " + where(it->second.origin);
  auto* arr = t["v"].as_array();
  if (!arr) throw ConfigError(bad);
  std::vector<double> out;
  for (auto& node : *arr) {
    auto v = node.value<double>();
    if (!v) throw ConfigError(bad);
    out.push_back(*v);
  }
  return out;
}

std::vector<std::string> Config::unknown_keys() const {
  std::lock_guard<std::mutex> lock(known_->mutex);
  std::vector<std::string> out;
  for (const auto& [key, value] : values_)
    if (!known_->defaults.count(key)) out.push_back(key);
  return out;
}

void Config::check_known() const {
  const std::vector<std::string> unknown = unknown_keys();
  if (unknown.empty()) return;
  std::string msg = "config: ";
  std::lock_guard<std::mutex> lock(known_->mutex);
  for (size_t k = 0; k < unknown.size(); ++k) {
    const std::string& key = unknown[k];
    msg += (k ? "; " : "") + std::string("unknown key '") + key + "' " + where(values_.at(key).origin);
    // The nearest known key, when it is near enough to be a typo of it.
    std::string best;
    size_t best_d = std::max<size_t>(3, key.size() / 4) + 1;
    for (const auto& [known, _] : known_->defaults) {
      size_t d = distance(key, known);
      if (d < best_d) best_d = d, best = known;
    }
    if (!best.empty()) msg += " (did you mean '" + best + "'?)";
  }
  msg += "; `" + program_ + " --help` lists the keys it knows";
  throw ConfigError(msg);
}

std::string Config::usage() const {
  const std::vector<std::string> unknown = unknown_keys();
  std::ostringstream o;
  o << "usage: " << program_ << " [--config FILE] [--set KEY=VALUE]... [--KEY=VALUE]...\n"
    << "       " << program_ << " --help | --version\n";
  for (const auto& line : usage_lines_) o << "       " << line << "\n";
  o << "\nkeys, with the defaults that apply when neither the file nor the command line gives them"
       " (an unknown key is an error):\n";
  std::lock_guard<std::mutex> lock(known_->mutex);
  size_t width = 0;
  for (const auto& [key, _] : known_->defaults) width = std::max(width, key.size());
  width = std::min<size_t>(width, 40);
  for (const auto& [key, fallback] : known_->defaults) {
    o << "  " << std::left << std::setw(static_cast<int>(width)) << key << " = " << fallback;
    auto it = values_.find(key);
    if (it != values_.end()) o << "    (now " << it->second.text << " " << where(it->second.origin) << ")";
    o << "\n";
  }
  if (!unknown.empty()) {
    o << "\nunknown keys (without --help, an error):\n";
    for (const auto& key : unknown) o << "  " << key << " " << where(values_.at(key).origin) << "\n";
  }
  return o.str();
}

std::map<std::string, std::string> Config::dump() const {
  std::map<std::string, std::string> out;
  for (const auto& [key, value] : values_) out[key] = value.text;
  return out;
}

std::string lcm_url(const Config& config) {
  const char* fallback = "udpm://239.255.76.67:7667?ttl=0&recv_buf_size=4194304";
  config.declare("lcm_url", std::string("$LCM_DEFAULT_URL, else \"") + fallback + "\"");
  if (config.has("lcm_url")) return config.get_string("lcm_url", "");
  if (const char* env = std::getenv("LCM_DEFAULT_URL")) return env;
  return fallback;
}

}  // namespace tiltmap
