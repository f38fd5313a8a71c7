// Service parameters: one TOML file, overridden on the command line (docs/design.md §2).
//
//   my_service --config sync.toml --set sync.algorithm=2 --set lcm_url=udpm://...
//
// Keys are dotted paths ("sync.algorithm"); a value given with --set is parsed as TOML
// (2, 0.5, true, "text").  Getters take the default that applies when the key is absent and
// throw ConfigError for a value of the wrong type, so a typo in a file is a clear message.
#pragma once
#include <map>
#include <stdexcept>
#include <string>
#include <vector>

namespace tiltmap {

struct ConfigError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

class Config {
 public:
  // Parses argv: --config FILE (TOML), --set key=value (repeatable), --key=value and
  // "--key value" as shorthands for --set.  Unknown positional arguments are kept in positional().
  static Config from_args(int argc, char** argv);
  static Config from_toml_text(const std::string& text);

  void set(const std::string& key, const std::string& toml_value);

  bool has(const std::string& key) const;
  double get_double(const std::string& key, double fallback) const;
  int64_t get_int(const std::string& key, int64_t fallback) const;
  bool get_bool(const std::string& key, bool fallback) const;
  std::string get_string(const std::string& key, const std::string& fallback) const;
  std::vector<double> get_doubles(const std::string& key, const std::vector<double>& fallback) const;

  const std::vector<std::string>& positional() const { return positional_; }
  // Every key and its value as text, for logs and summaries.
  std::map<std::string, std::string> dump() const;

 private:
  std::map<std::string, std::string> values_;  // flattened dotted key -> TOML value text
  std::vector<std::string> positional_;
  void load_toml(const std::string& text, const std::string& origin);
};

// The LCM URL a process uses: --set lcm_url=..., else $LCM_DEFAULT_URL, else LCM's default with
// ttl=0 (this host only; docs/design.md §1).
std::string lcm_url(const Config& config);

}  // namespace tiltmap
