// The synthetic TEST pairs as a raw calibrated camera takes them (synth.h write_synthetic_rig):
// example data for the camera tools (defom_infer --calib) that needs no download.
#include <cstdio>
#include <filesystem>
#include <ostream>
#include <string>

#include "synth/synth.h"
#include "geometry/calib.h"
#include "geometry/depth.h"
#include "geometry/rectify.h"
#include "io/formats.h"

namespace defom::synth {

std::size_t write_synthetic_rig(const SynthOptions& opts, std::ostream* progress) {
  const bool list = opts.layout == "list";
  const std::string root = opts.out, rig_dir = root + "/rig";
  const geom::StereoCalibration calib = geom::example_raw_rig(cv::Size(opts.width, opts.height));
  // The rendered pair is the rig's rectified view: the same maps defom_infer --calib builds.
  const geom::Rectifier rect(calib, calib.image_size, 0.0);
  std::filesystem::create_directories(rig_dir);
  geom::write_opencv_calibration(rig_dir + "/rig.yml", calib);
  std::size_t files = 1;
  int k = 0;
  const std::string pass = opts.final_pass ? "final" : "clean";
  for (const SynthPair& p : synthetic_layout(opts)) {
    if (p.part != SynthPart::ThingsTest) continue;
    char name[16];
    std::snprintf(name, sizeof name, "%06d", k);
    std::string left, right, disp;
    if (list) {
      left = root + "/test/left/" + name + ".png";
      right = root + "/test/right/" + name + ".png";
      disp = root + "/test/disparity/" + name + ".pfm";
    } else {
      left = root + "/" + p.image(pass, "left");
      right = root + "/" + p.image(pass, "right");
      disp = root + "/" + p.disparity("left");
    }
    cv::Mat raw_l, raw_r;
    rect.unrectify(io::read_image_rgb(left), io::read_image_rgb(right), raw_l, raw_r);
    cv::Mat u8;
    raw_l.convertTo(u8, CV_8U);
    io::write_image_rgb(rig_dir + "/raw/left/" + name + ".png", u8);
    raw_r.convertTo(u8, CV_8U);
    io::write_image_rgb(rig_dir + "/raw/right/" + name + ".png", u8);
    const cv::Mat d = io::read_pfm(disp);
    io::write_pfm(rig_dir + "/disparity/" + name + ".pfm", d);
    io::write_pfm(rig_dir + "/depth/" + name + ".pfm",
                  geom::depth_from_disparity(d, rect.intrinsics()));
    files += 4;
    ++k;
  }
  if (progress) {
    const auto& in = rect.intrinsics();
    char rig_text[96];
    std::snprintf(rig_text, sizeof rig_text, "rectified fx %.1f px, baseline %.3f m", in.fx,
                  in.baseline_m);
    *progress << "synth: " << k << " TEST pairs as a raw calibrated camera -> " << rig_dir
              << " (rig.yml; " << rig_text << ")" << std::endl;
  }
  return files;
}

}  // namespace defom::synth
