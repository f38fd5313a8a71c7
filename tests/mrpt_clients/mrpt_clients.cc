// MRPT's CHokuyoURG and CPtuDPerception against devsim's emulated devices.
//   tiltmap-mrpt-clients hokuyo PORT NSCANS  -> one line per scan: "scan <n> <aperture> <r0> <r1> ..." (m, 0 = invalid)
//   tiltmap-mrpt-clients ptu PORT            -> moves the unit and prints what it reads back
// Exit code 0 when every call succeeded.
#include <mrpt/hwdrivers/CHokuyoURG.h>
#include <mrpt/hwdrivers/CPtuDPerception.h>
#include <mrpt/obs/CObservation2DRangeScan.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <thread>

namespace {

int hokuyo(const std::string& port, int nscans) {
  mrpt::hwdrivers::CHokuyoURG laser;
  laser.setSerialPort(port);
  if (!laser.turnOn()) {
    std::printf("error turnOn\n");
    return 1;
  }
  int got = 0;
  for (int tries = 0; got < nscans && tries < 400; ++tries) {
    bool there = false, hwError = false;
    mrpt::obs::CObservation2DRangeScan obs;
    laser.doProcessSimple(there, obs, hwError);
    if (hwError) {
      std::printf("error hardware\n");
      return 2;
    }
    if (!there) {
      std::this_thread::sleep_for(std::chrono::milliseconds(15));
      continue;
    }
    std::printf("scan %d %.6f %zu", got, obs.aperture, obs.getScanSize());
    for (size_t i = 0; i < obs.getScanSize(); ++i)
      std::printf(" %.3f", obs.getScanRangeValidity(i) ? obs.getScanRange(i) : 0.0f);
    std::printf("\n");
    std::fflush(stdout);
    ++got;
  }
  laser.turnOff();
  return got == nscans ? 0 : 3;
}

int ptu(const std::string& port) {
  mrpt::hwdrivers::CPtuDPerception unit;
  if (!unit.init(port)) {
    std::printf("error init\n");
    return 1;
  }
  double res_p = 0, pos = 0, lim = 0;
  bool ok = true;
  auto report = [&](const char* what, bool r, double v) {
    std::printf("%s %d %.9f\n", what, r ? 1 : 0, v);
    ok = ok && r;
  };
  unit.clearErrors();
  {
    const bool r = unit.absPosQ('P', pos);
    report("absPosQ_P", r, pos);
  }
  {
    const bool r = unit.moveToAbsPos('P', 0.2);
    report("moveToAbsPos_P", r, 0.2);
  }
  {
    const bool r = unit.moveToAbsPos('T', -0.1);
    report("moveToAbsPos_T", r, -0.1);
  }
  {
    const bool r = unit.aWait();
    report("aWait", r, 0);
  }
  {
    const bool r = unit.absPosQ('P', pos);
    report("absPosQ_P", r, pos);
  }
  {
    const bool r = unit.absPosQ('T', pos);
    report("absPosQ_T", r, pos);
  }
  {
    const bool r = unit.maxPosQ('T', lim);
    report("maxPosQ_T", r, lim);
  }
  {
    const bool r = unit.minPosQ('T', lim);
    report("minPosQ_T", r, lim);
  }
  {
    const bool r = unit.speedQ('P', res_p);
    report("speedQ_P", r, res_p);
  }
  {
    const bool r = unit.baseSpeedQ('T', res_p);
    report("baseSpeedQ_T", r, res_p);
  }
  {
    const bool r = unit.acelerationQ('T', res_p);
    report("acelerationQ_T", r, res_p);
  }
  {
    const bool r = unit.upperSpeedQ('T', res_p);
    report("upperSpeedQ_T", r, res_p);
  }
  bool beyond = unit.moveToAbsPos('T', 1.0);  // beyond +31 deg: the unit must refuse
  std::printf("beyond %d maxLimitError %d\n", beyond ? 1 : 0, unit.maxLimitError() ? 1 : 0);
  {
    const bool r = unit.reset();
    report("reset", r, 0);
  }
  {
    const bool r = unit.absPosQ('T', pos);
    report("absPosQ_T", r, pos);
  }
  unit.close();
  return ok && !beyond ? 0 : 4;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 3) {
    std::fprintf(stderr, "usage: %s hokuyo PORT NSCANS | ptu PORT\n", argv[0]);
    return 64;
  }
  const std::string what = argv[1], port = argv[2];
  try {
    if (what == "hokuyo") return hokuyo(port, argc > 3 ? std::atoi(argv[3]) : 3);
    if (what == "ptu") return ptu(port);
  } catch (const std::exception& e) {
    std::printf("error exception %s\n", e.what());
    return 5;
  }
  return 64;
}
