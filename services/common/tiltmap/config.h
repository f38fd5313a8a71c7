// Service parameters: one TOML file, overridden on the command line (docs/design.md §2).
//
//   my_service --config sync.toml --set sync.algorithm=2 --set lcm_url=udpm://...
//   my_service --help        (every key the service reads, with its default; exit 0)
//   my_service --version     (the project's version; exit 0)
//
// Keys are dotted paths ("sync.algorithm"); a value given with --set is parsed as TOML
// (2, 0.5, true, "text").  Getters take the default that applies when the key is absent and
// throw ConfigError for a value of the wrong type, so a typo in a value is a clear message.
//
// Known keys: a service declares a key by reading it.  Every getter (and has(), and declare())
// records the key and its default, in one set shared by every copy of the Config, so the
// getter's own default is the only place a key and its default are written down.  Once a
// service has read its configuration (Service::end_startup(), which Service::run() calls),
// check_known() refuses any key from the file or the command line that nothing read, naming the
// key, where it came from and the nearest known key; --help prints the same set.
#pragma once
#include <map>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

namespace tiltmap {

struct ConfigError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

// The project's version (pyproject.toml's, passed to the build by CMake).
const char* project_version();

class Config {
 public:
  Config();

  // Parses argv: --config FILE (TOML), --set key=value (repeatable), --key=value and
  // "--key value" as shorthands for --set.  --help / -h set help_requested(); --version prints
  // "<program> <version>" on stdout and exits 0.  Unknown positional arguments are kept in
  // positional().
  static Config from_args(int argc, char** argv);
  static Config from_toml_text(const std::string& text, const std::string& origin = "<text>");

  // `origin`: the file the value came from, or the command-line argument that gave it ("--set k=v");
  // empty: "--set key=value".
  void set(const std::string& key, const std::string& toml_value, const std::string& origin = "");

  bool has(const std::string& key) const;
  double get_double(const std::string& key, double fallback) const;
  int64_t get_int(const std::string& key, int64_t fallback) const;
  bool get_bool(const std::string& key, bool fallback) const;
  std::string get_string(const std::string& key, const std::string& fallback) const;
  std::vector<double> get_doubles(const std::string& key, const std::vector<double>& fallback) const;
  // Declares a key without reading it, for a default that is not a plain value
  // ("$LCM_DEFAULT_URL, else ...").  The first declaration of a key is the one --help shows.
  void declare(const std::string& key, const std::string& default_text) const;

  // Keys given in the file or on the command line that nothing has declared.
  std::vector<std::string> unknown_keys() const;
  // Throws ConfigError naming every unknown key, where it was given and the nearest known key.
  void check_known() const;

  bool help_requested() const { return help_; }
  const std::string& program() const { return program_; }
  // The --help text: usage lines, then every declared key with its default (and the value in
  // force, with its origin, when the file or the command line gave one).
  std::string usage() const;
  // A line added under the standard usage lines (a service's own flags).
  void add_usage(const std::string& line) { usage_lines_.push_back(line); }

  const std::vector<std::string>& positional() const { return positional_; }
  // Every key and its value as text, for logs and summaries.
  std::map<std::string, std::string> dump() const;

 private:
  struct Value {
    std::string text;    // the TOML value text
    std::string origin;  // the file it came from, or the command-line argument ("--set k=v")
  };
  struct Known;                          // the declared keys, shared by copies
  std::map<std::string, Value> values_;  // flattened dotted key -> value
  std::shared_ptr<Known> known_;
  std::vector<std::string> positional_;
  std::vector<std::string> usage_lines_;
  std::string program_ = "tiltmap-service";
  bool help_ = false;
  void load_toml(const std::string& text, const std::string& origin);
  void note(const std::string& key, const std::string& default_text) const;
};

// The LCM URL a process uses: --set lcm_url=..., else $LCM_DEFAULT_URL, else LCM's default with
// ttl=0 (this host only; docs/design.md §1).
std::string lcm_url(const Config& config);

}  // namespace tiltmap
