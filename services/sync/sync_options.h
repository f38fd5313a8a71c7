// sync's configuration: the keys of sync.toml (and --set, --calibration) read into the options of
// the converter, the scan queue, the sweep controller and the channel names.
#pragma once
#include <map>
#include <string>

#include "scan_converter.h"
#include "scan_queue.h"
#include "sweep_controller.h"
#include "tiltmap/config.h"

namespace tiltmap::sync {

struct SyncOptions {
  MountGeometry mount;
  ConverterOptions converter;
  Pose2D initial_pose;
  ScanQueueOptions queue;
  SweepOptions sweep;
  // The configured sweep (tilt_init_angle etc.), rad: read, but a SWEEP_REQUEST carries its own
  // tilts; only its pan (sweep.pan_init) is used, for a request without pans.
  double tilt_init = -45 * M_PI / 180, tilt_end = 15 * M_PI / 180, tilt_inc = 0.5 * M_PI / 180;
  std::map<std::string, std::string> channels;  // message name (LASER_SCAN ...) -> channel

  // Throws ConfigError for a bad value, and for a calibration file that does not read whole.
  static SyncOptions from_config(const Config& c);
  const std::string& ch(const std::string& name) const { return channels.at(name); }
};

}  // namespace tiltmap::sync
