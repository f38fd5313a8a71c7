// tiltmap-lcm-roundtrip: the C++ end of the Python <-> C++ round trip of every LCM type.
// A message on RT_IN_<type> is decoded as tiltmap_lcm::<type> (fingerprint and size checked),
// encoded again and published on RT_OUT_<type>; the test compares the bytes.  Anything that does
// not decode is counted and answered on RT_ERR_<type> with the reason, never a crash.
//
//   tiltmap-lcm-roundtrip [--set lcm_url=...] [--set in_prefix=RT_IN_] [--set out_prefix=RT_OUT_]
#include <cstdint>
#include <functional>
#include <map>
#include <string>
#include <vector>

#include "roundtrip_types.h"
#include "tiltmap/service.h"

namespace {

using Reencoder = std::function<bool(const void*, int, std::vector<uint8_t>&)>;

// Decodes exactly `size` bytes as T and encodes the result again.
template <class T>
bool reencode(const void* data, int size, std::vector<uint8_t>& out) {
  T msg;
  if (msg.decode(data, 0, size) != size) return false;
  int n = msg.getEncodedSize();
  out.resize(n);
  return msg.encode(out.data(), 0, n) == n;
}

std::map<std::string, Reencoder> type_table() {
  std::map<std::string, Reencoder> table;
#define X(type) table[#type] = &reencode<tiltmap_lcm::type>;
  TILTMAP_LCM_TYPES(X)
#undef X
  return table;
}

class Echo {
 public:
  Echo(tiltmap::Service& svc, std::string in_prefix, std::string out_prefix)
      : svc_(svc), in_(std::move(in_prefix)), out_(std::move(out_prefix)), table_(type_table()) {}

  const std::map<std::string, Reencoder>& table() const { return table_; }

  void on_message(const lcm::ReceiveBuffer* rb, const std::string& channel) {
    std::string type = channel.substr(in_.size());
    auto it = table_.find(type);
    if (it == table_.end()) {
      answer_error(type, "no type " + type + " in lcmtypes/");
      svc_.reject("unknown_type", "RT_IN for unknown type " + type);
      return;
    }
    std::vector<uint8_t> out;
    if (!it->second(rb->data, static_cast<int>(rb->data_size), out)) {
      answer_error(type, "does not decode as " + type + " (" + std::to_string(rb->data_size) + " bytes)");
      svc_.reject("decode_failed", channel + ": does not decode as " + type);
      return;
    }
    svc_.lcm().publish(out_ + type, out.data(), static_cast<unsigned>(out.size()));
    svc_.heartbeat().count("echoed");
  }

 private:
  void answer_error(const std::string& type, const std::string& reason) {
    svc_.lcm().publish("RT_ERR_" + type, reason.data(), static_cast<unsigned>(reason.size()));
  }

  tiltmap::Service& svc_;
  std::string in_, out_;
  std::map<std::string, Reencoder> table_;
};

}  // namespace

int main(int argc, char** argv) {
  try {
    tiltmap::Config config = tiltmap::Config::from_args(argc, argv);
    tiltmap::Service svc("lcm_roundtrip", config);
    Echo echo(svc, config.get_string("in_prefix", "RT_IN_"), config.get_string("out_prefix", "RT_OUT_"));
    std::string types;
    for (const auto& [name, _] : echo.table()) types += (types.empty() ? "" : " ") + name;
    svc.heartbeat().set_detail("types: " + types);  // the test checks this list against lcmtypes/
    svc.lcm().subscribe(config.get_string("in_prefix", "RT_IN_") + ".*", &Echo::on_message, &echo);
    return svc.run();
  } catch (const std::exception& e) {
    tiltmap::log_error(e.what());
    return 1;
  }
}
