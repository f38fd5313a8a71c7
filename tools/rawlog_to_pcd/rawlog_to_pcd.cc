// tiltmap-rawlog-to-pcd RAWLOG OUT_PREFIX [--decimate N]
// Writes OUT_PREFIX_<k>.pcd for the k-th 3D observation of an MRPT rawlog: the points in the
// robot frame (the observation's sensorPose applied), VIEWPOINT = the sensor's position.
#include <mrpt/io/CFileGZInputStream.h>
#include <mrpt/maps/CSimplePointsMap.h>
#include <mrpt/obs/CObservation3DRangeScan.h>
#include <mrpt/obs/CObservationVelodyneScan.h>
#include <mrpt/obs/CRawlog.h>
#include <mrpt/obs/T3DPointsProjectionParams.h>
#include <mrpt/serialization/CArchive.h>

#include <cstdio>
#include <cstdlib>
#include <string>

using namespace mrpt;

static void write_pcd(const std::string& path, const maps::CSimplePointsMap& pts, const poses::CPose3D& sensor,
                      int decimate) {
  FILE* f = std::fopen(path.c_str(), "w");
  if (!f) {
    std::perror(path.c_str());
    std::exit(1);
  }
  size_t n = 0;
  for (size_t k = 0; k < pts.size(); k += decimate) ++n;
  std::fprintf(f,
               "# .PCD v0.7 - from an MRPT rawlog by tiltmap-rawlog-to-pcd\nVERSION 0.7\nFIELDS x y z\n"
               "SIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH %zu\nHEIGHT 1\nVIEWPOINT %.6f %.6f %.6f 1 0 0 0\n"
               "POINTS %zu\nDATA ascii\n",
               n, sensor.x(), sensor.y(), sensor.z(), n);
  for (size_t k = 0; k < pts.size(); k += decimate) {
    float x, y, z;
    pts.getPoint(k, x, y, z);
    std::fprintf(f, "%.4f %.4f %.4f\n", x, y, z);
  }
  std::fclose(f);
  std::printf("%s: %zu points, sensor at (%.3f, %.3f, %.3f) ypr (%.1f, %.1f, %.1f) deg\n", path.c_str(), n, sensor.x(),
              sensor.y(), sensor.z(), RAD2DEG(sensor.yaw()), RAD2DEG(sensor.pitch()), RAD2DEG(sensor.roll()));
}

int main(int argc, char** argv) {
  if (argc < 3) {
    std::fprintf(stderr, "usage: %s RAWLOG OUT_PREFIX [--decimate N]\n", argv[0]);
    return 2;
  }
  int decimate = 1;
  if (argc >= 5 && std::string(argv[3]) == "--decimate") decimate = std::max(1, std::atoi(argv[4]));
  mrpt::io::CFileGZInputStream in(argv[1]);
  auto arch = mrpt::serialization::archiveFrom(in);
  int k = 0;
  for (;;) {
    mrpt::serialization::CSerializable::Ptr obj;
    try {
      arch >> obj;
    } catch (...) {
      break;
    }
    auto obs = std::dynamic_pointer_cast<obs::CObservation>(obj);
    if (!obs) continue;
    maps::CSimplePointsMap pts;
    poses::CPose3D sensor;
    obs->getSensorPose(sensor);
    if (auto o3d = std::dynamic_pointer_cast<obs::CObservation3DRangeScan>(obs)) {
      o3d->load();
      obs::T3DPointsProjectionParams pp;
      pp.takeIntoAccountSensorPoseOnRobot = true;
      o3d->unprojectInto(pts, pp);
    } else if (auto vel = std::dynamic_pointer_cast<obs::CObservationVelodyneScan>(obs)) {
      vel->generatePointCloud();
      for (size_t i = 0; i < vel->point_cloud.size(); ++i) {
        double gx, gy, gz;
        sensor.composePoint(vel->point_cloud.x[i], vel->point_cloud.y[i], vel->point_cloud.z[i], gx, gy, gz);
        pts.insertPoint(gx, gy, gz);
      }
    } else {
      continue;
    }
    write_pcd(std::string(argv[2]) + "_" + std::to_string(k++) + ".pcd", pts, sensor, decimate);
  }
  return k > 0 ? 0 : 1;
}
