// The dataset listings of the fine-tuning sets (Sintel, Falling Things, TartanAir, CARLA, IRS,
// CREStereo, InStereo2K, Booster, 3D Ken Burns, Virtual KITTI 2; layouts in datasets.h, following
// the reference's core/stereo_datasets.py; files paired by path).
#include <string>
#include <utility>
#include <vector>

#include "data/datasets.h"
#include "data/datasets_util.h"

namespace defom::data {

using namespace detail;  // the listing helpers (datasets_util.h)

// ---- fine-tuning sets ------------------------------------------------------------------------

std::unique_ptr<StereoDataset> make_sintel_stereo(const std::string& root,
                                                  const std::string& pass) {
  const std::string name = "sintel_stereo";
  Lister l(name, root);
  l.require_root();
  const std::string base = join_path(l.root(), "training");
  std::vector<std::string> left_dirs;
  if (pass.empty()) {
    left_dirs = glob(base, "*_left", Want::Dirs);
  } else {
    if (pass != "clean" && pass != "final") {
      fail(name, "unknown render pass '" + pass + "' (expected clean or final)");
    }
    const std::string d = join_path(base, pass + "_left");
    if (!is_dir(d)) fail(name, "folder not found: " + d);
    left_dirs = {d};
  }
  for (const std::string& ldir : left_dirs) {
    const std::string rdir = replace_suffix(ldir, "_left", "_right");
    for (const std::string& left : glob(ldir, "*/frame_*.png")) {
      const std::string rel = relative_to(ldir, left);  // <scene>/frame_<n>.png
      SampleFiles s;
      s.left = left;
      s.right = join_path(rdir, rel);
      s.disp = join_path(join_path(base, "disparities"), rel);
      s.mask = join_path(join_path(base, "occlusions"), rel);
      l.require("right image", left, s.right);
      l.require("ground truth", left, s.disp);
      l.require("occlusion mask", left, s.mask);
      s.encoding = DispEncoding::SintelRgb;
      l.add(std::move(s));
    }
  }
  return make_list(name, false, l.finish("training/<pass>_left/<scene>/frame_*.png"));
}

std::unique_ptr<StereoDataset> make_falling_things(const std::string& root) {
  const std::string name = "falling_things";
  Lister l(name, root);
  l.require_root();
  std::vector<std::string> lefts = glob(l.root(), "fat/single/*/*/*.left.jpg");
  for (const std::string& m : glob(l.root(), "fat/mixed/*/*.left.jpg")) lefts.push_back(m);
  for (const std::string& left : lefts) {
    SampleFiles s;
    s.left = left;
    s.right = replace_suffix(left, ".left.jpg", ".right.jpg");
    s.disp = replace_suffix(left, ".left.jpg", ".left.depth.png");
    s.meta = join_path(parent_of(left), "_camera_settings.json");
    l.require("right image", left, s.right);
    l.require("ground truth", left, s.disp);
    l.require("camera settings", left, s.meta);
    const std::string dr = replace_suffix(left, ".left.jpg", ".right.depth.png");
    if (io::file_exists(dr)) s.disp_right = dr;
    s.encoding = DispEncoding::FallingThingsDepth;
    l.add(std::move(s));
  }
  return make_list(name, false, l.finish("fat/single/*/*/*.left.jpg or fat/mixed/*/*.left.jpg"));
}

std::unique_ptr<StereoDataset> make_tartan_air(const std::string& root) {
  const std::string name = "tartan_air";
  Lister l(name, root);
  l.require_root();
  const std::string pattern = "*/*/*/*/image_left/*_left.png";
  for (const std::string& left : glob(l.root(), pattern)) {
    const std::string seq = parent_of(parent_of(left));
    const std::string frame = replace_suffix(file_name_of(left), "_left.png", "");
    SampleFiles s;
    s.left = left;
    s.right = join_path(join_path(seq, "image_right"), frame + "_right.png");
    s.disp = join_path(join_path(seq, "depth_left"), frame + "_left_depth.npy");
    l.require("right image", left, s.right);
    l.require("ground truth", left, s.disp);
    const std::string dr = join_path(join_path(seq, "depth_right"), frame + "_right_depth.npy");
    if (io::file_exists(dr)) s.disp_right = dr;
    s.encoding = DispEncoding::TartanAirNpy;
    l.add(std::move(s));
  }
  return make_list(name, false, l.finish(pattern));
}

std::unique_ptr<StereoDataset> make_carla_highres(const std::string& root) {
  const std::string name = "carla_highres";
  Lister l(name, root);
  l.require_root();
  for (const std::string& left : glob(l.root(), "trainingF/*/im0.png")) {
    const std::string dir = parent_of(left);
    SampleFiles s;
    s.left = left;
    s.right = join_path(dir, "im1.png");
    s.disp = join_path(dir, "disp0GT.pfm");
    l.require("right image", left, s.right);
    l.require("ground truth", left, s.disp);
    if (io::file_exists(join_path(dir, "disp1GT.pfm")))
      s.disp_right = join_path(dir, "disp1GT.pfm");
    s.encoding = DispEncoding::Pfm;
    l.add(std::move(s));
  }
  return make_list(name, false, l.finish("trainingF/<scene>/im0.png"));
}

std::unique_ptr<StereoDataset> make_irs(const std::string& root) {
  const std::string name = "irs";
  Lister l(name, root);
  l.require_root();
  for (const std::string& left : glob(l.root(), "*/*/l_*.png")) {
    if (relative_to(l.root(), left).find("QAOfficeAndSecurityRoom2_Night") != std::string::npos) {
      continue;  // the reference's "bad scenes"
    }
    const std::string dir = parent_of(left);
    const std::string n = replace_suffix(file_name_of(left).substr(2), ".png", "");
    SampleFiles s;
    s.left = left;
    s.right = join_path(dir, "r_" + n + ".png");
    s.disp = join_path(dir, "d_" + n + ".pfm");
    l.require("right image", left, s.right);
    l.require("ground truth", left, s.disp);
    s.encoding = DispEncoding::Pfm;
    l.add(std::move(s));
  }
  return make_list(name, false, l.finish("<category>/<scene>/l_*.png"));
}

std::unique_ptr<StereoDataset> make_crestereo(const std::string& root) {
  const std::string name = "crestereo";
  Lister l(name, root);
  l.require_root();
  for (const std::string& left : glob(l.root(), "*/*_left.jpg")) {
    SampleFiles s;
    s.left = left;
    s.right = replace_suffix(left, "_left.jpg", "_right.jpg");
    s.disp = replace_suffix(left, "_left.jpg", "_left.disp.png");
    l.require("right image", left, s.right);
    l.require("ground truth", left, s.disp);
    const std::string dr = replace_suffix(left, "_left.jpg", "_right.disp.png");
    if (io::file_exists(dr)) s.disp_right = dr;
    s.encoding = DispEncoding::Png16CREStereo;
    l.add(std::move(s));
  }
  return make_list(name, false, l.finish("<subset>/*_left.jpg"));
}

std::unique_ptr<StereoDataset> make_instereo2k(const std::string& root, Split split) {
  const std::string name = "instereo2k";
  Lister l(name, root);
  l.require_root();
  const std::string pattern = split == Split::Train ? "part*/*/left.png" : "test/*/left.png";
  for (const std::string& left : glob(l.root(), pattern)) {
    const std::string dir = parent_of(left);
    SampleFiles s;
    s.left = left;
    s.right = join_path(dir, "right.png");
    s.disp = join_path(dir, "left_disp.png");
    l.require("right image", left, s.right);
    l.require("ground truth", left, s.disp);
    if (io::file_exists(join_path(dir, "right_disp.png")))
      s.disp_right = join_path(dir, "right_disp.png");
    s.encoding = DispEncoding::Png16InStereo;
    l.add(std::move(s));
  }
  return make_list(name, true, l.finish(pattern));
}

std::unique_ptr<StereoDataset> make_booster(const std::string& root, Split split) {
  const std::string name = "booster";
  Lister l(name, root);
  l.require_root();
  const std::string set = split == Split::Train ? "train" : "test";
  for (const std::string& scene : glob(l.root(), set + "/balanced/*", Want::Dirs)) {
    const std::vector<std::string> lefts = glob(scene, "camera_00/im*.png");
    const std::vector<std::string> rights = glob(scene, "camera_02/im*.png");
    if (lefts.empty()) fail(name, "no left images in " + join_path(scene, "camera_00/im*.png"));
    if (rights.empty()) {
      fail(name, "no right image for " + lefts[0] + " (expected " +
                     join_path(scene, "camera_02/im*.png") + ")");
    }
    const std::string disp = join_path(scene, "disp_00.npy");
    const std::string disp_right = join_path(scene, "disp_02.npy");
    if (split == Split::Train) {
      l.require("ground truth", lefts[0], disp);
      for (const std::string& left : lefts) {
        for (const std::string& right : rights) {
          SampleFiles s;
          s.left = left;
          s.right = right;
          s.disp = disp;
          if (io::file_exists(disp_right)) s.disp_right = disp_right;
          s.encoding = DispEncoding::BoosterNpy;
          l.add(std::move(s));
        }
      }
    } else {
      if (lefts.size() != rights.size()) {
        fail(name, std::to_string(lefts.size()) + " left but " + std::to_string(rights.size()) +
                       " right images in " + scene);
      }
      for (std::size_t i = 0; i < lefts.size(); ++i) {
        SampleFiles s;
        s.left = lefts[i];
        s.right = rights[i];
        l.add(std::move(s));
      }
    }
  }
  return make_list(name, true, l.finish(set + "/balanced/<scene>/camera_00/im*.png"));
}

std::unique_ptr<StereoDataset> make_3dkenburns(const std::string& root) {
  const std::string name = "3dkenburns";
  ensure_openexr_enabled();  // here, before loader threads decode (setenv is not thread-safe)
  Lister l(name, root);
  l.require_root();
  for (const std::string& left : glob(l.root(), "*/*l-image.png")) {
    const std::string dir = parent_of(left);
    const std::string stem = replace_suffix(file_name_of(left), "l-image.png", "");  // 00001-b
    const auto dash = stem.rfind('-');
    if (dash == std::string::npos || dash == 0) {
      fail(name, "unexpected image name " + left + " (expected <frame>-<b|t>l-image.png)");
    }
    const std::string frame = stem.substr(0, dash);
    SampleFiles s;
    s.left = left;
    s.right = join_path(dir, stem + "r-image.png");
    l.require("right image", left, s.right);
    const std::string depth_dir = dir + "-depth";
    for (const std::string& d : {dir, depth_dir}) {
      if (io::file_exists(join_path(d, stem + "l-depth.exr"))) {
        s.disp = join_path(d, stem + "l-depth.exr");
        if (io::file_exists(join_path(d, stem + "r-depth.exr")))
          s.disp_right = join_path(d, stem + "r-depth.exr");
        break;
      }
    }
    if (s.disp.empty()) {
      fail(name, "no ground truth for " + left + " (expected " +
                     join_path(dir, stem + "l-depth.exr") + " or " +
                     join_path(depth_dir, stem + "l-depth.exr") + ")");
    }
    s.meta = join_path(dir, frame + "-meta.json");
    l.require("metadata", left, s.meta);
    s.encoding = DispEncoding::KenBurnsExr;
    l.add(std::move(s));
  }
  return make_list(name, false, l.finish("<scene>/<frame>-<b|t>l-image.png"));
}

std::unique_ptr<StereoDataset> make_vkitti2(const std::string& root) {
  const std::string name = "vkitti2";
  Lister l(name, root);
  l.require_root();
  const std::string pattern = "Scene*/*/frames/rgb/Camera_0/rgb_*.jpg";
  for (const std::string& left : glob(l.root(), pattern)) {
    const std::string frames = parent_of(parent_of(parent_of(left)));  // .../frames
    const std::string n = replace_suffix(file_name_of(left).substr(4), ".jpg", "");
    SampleFiles s;
    s.left = left;
    s.right = join_path(frames, "rgb/Camera_1/rgb_" + n + ".jpg");
    s.disp = join_path(frames, "depth/Camera_0/depth_" + n + ".png");
    l.require("right image", left, s.right);
    l.require("ground truth", left, s.disp);
    const std::string dr = join_path(frames, "depth/Camera_1/depth_" + n + ".png");
    if (io::file_exists(dr)) s.disp_right = dr;
    s.encoding = DispEncoding::VKitti2Depth;
    l.add(std::move(s));
  }
  return make_list(name, false, l.finish(pattern));
}

}  // namespace defom::data
