#include "tiltmap/config.h"

#include <cstdlib>
#include <fstream>
#include <sstream>
#include <toml++/toml.h>

namespace tiltmap {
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

}  // namespace

void Config::load_toml(const std::string& text, const std::string& origin) {
  try {
    toml::table table = toml::parse(text, origin);
    flatten(table, "", values_);
  } catch (const toml::parse_error& e) {
    std::ostringstream msg;
    msg << "config: " << origin << ":" << e.source().begin.line << ": " << e.description();
    throw ConfigError(msg.str());
  }
}

Config Config::from_toml_text(const std::string& text) {
  Config c;
  c.load_toml(text, "<text>");
  return c;
}

Config Config::from_args(int argc, char** argv) {
  Config c;
  std::vector<std::pair<std::string, std::string>> overrides;
  for (int k = 1; k < argc; ++k) {
    std::string arg = argv[k];
    if (arg == "--config" && k + 1 < argc) {
      std::ifstream in(argv[++k]);
      if (!in) throw ConfigError(std::string("config: cannot read ") + argv[k]);
      std::stringstream buf;
      buf << in.rdbuf();
      c.load_toml(buf.str(), argv[k]);
    } else if (arg == "--set" && k + 1 < argc) {
      std::string kv = argv[++k];
      auto eq = kv.find('=');
      if (eq == std::string::npos) throw ConfigError("config: --set wants key=value, got " + kv);
      overrides.emplace_back(kv.substr(0, eq), kv.substr(eq + 1));
    } else if (arg.rfind("--", 0) == 0 && arg.size() > 2) {
      std::string body = arg.substr(2);
      auto eq = body.find('=');
      if (eq != std::string::npos) {
        overrides.emplace_back(body.substr(0, eq), body.substr(eq + 1));
      } else if (k + 1 < argc && std::string(argv[k + 1]).rfind("--", 0) != 0) {
        overrides.emplace_back(body, argv[++k]);
      } else {
        overrides.emplace_back(body, "true");
      }
    } else {
      c.positional_.push_back(arg);
    }
  }
  // Overrides win over the file whatever their order on the command line.
  for (auto& [key, value] : overrides) c.set(key, value);
  return c;
}

void Config::set(const std::string& key, const std::string& toml_value) {
  toml::table t = parse_value(key, toml_value);
  std::ostringstream text;
  t["v"].visit([&](auto&& v) { text << toml::toml_formatter{v, toml::format_flags::none}; });
  values_[key] = text.str();
}

bool Config::has(const std::string& key) const { return values_.count(key) > 0; }

namespace {
toml::table reparse(const std::string& key, const std::string& text) {
  return toml::parse("v = " + text, key);
}
}  // namespace

double Config::get_double(const std::string& key, double fallback) const {
  auto it = values_.find(key);
  if (it == values_.end()) return fallback;
  auto t = reparse(key, it->second);
  if (auto v = t["v"].value<double>()) return *v;
  throw ConfigError("config: '" + key + "' must be a number, got " + it->second);
}

int64_t Config::get_int(const std::string& key, int64_t fallback) const {
  auto it = values_.find(key);
  if (it == values_.end()) return fallback;
  auto t = reparse(key, it->second);
  if (auto v = t["v"].as_integer()) return v->get();
  throw ConfigError("config: '" + key + "' must be an integer, got " + it->second);
}

bool Config::get_bool(const std::string& key, bool fallback) const {
  auto it = values_.find(key);
  if (it == values_.end()) return fallback;
  auto t = reparse(key, it->second);
  if (auto v = t["v"].as_boolean()) return v->get();
  throw ConfigError("config: '" + key + "' must be true or false, got " + it->second);
}

std::string Config::get_string(const std::string& key, const std::string& fallback) const {
  auto it = values_.find(key);
  if (it == values_.end()) return fallback;
  auto t = reparse(key, it->second);
  if (auto v = t["v"].as_string()) return v->get();
  throw ConfigError("config: '" + key + "' must be a string, got " + it->second);
}

std::vector<double> Config::get_doubles(const std::string& key, const std::vector<double>& fallback) const {
  auto it = values_.find(key);
  if (it == values_.end()) return fallback;
  auto t = reparse(key, it->second);
  auto* arr = t["v"].as_array();
  if (!arr) throw ConfigError("config: '" + key + "' must be an array of numbers, got " + it->second);
  std::vector<double> out;
  for (auto& node : *arr) {
    auto v = node.value<double>();
    if (!v) throw ConfigError("config: '" + key + "' must be an array of numbers, got " + it->second);
    out.push_back(*v);
  }
  return out;
}

std::map<std::string, std::string> Config::dump() const { return values_; }

std::string lcm_url(const Config& config) {
  if (config.has("lcm_url")) return config.get_string("lcm_url", "");
  if (const char* env = std::getenv("LCM_DEFAULT_URL")) return env;
  return "udpm://239.255.76.67:7667?ttl=0&recv_buf_size=4194304";
}

}  // namespace tiltmap
