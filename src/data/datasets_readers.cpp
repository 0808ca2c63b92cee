// The dataset listings of the paper's sets: Scene Flow, KITTI, Middlebury, ETH3D (the
// fine-tuning sets are in datasets_finetune_readers.cpp; layouts documented in datasets.h; they
// follow the reference's
// core/stereo_datasets.py, but pair files by path instead of zipping separately sorted globs,
// so a missing file is reported instead of silently shifting the pairs).
#include <algorithm>
#include <fstream>
#include <iostream>
#include <set>
#include <sstream>
#include <utility>

#include "data/datasets.h"
#include "data/datasets_util.h"
#include "data/numpy_random.h"

namespace defom::data {

namespace {

using detail::fail;
using detail::file_name_of;
using detail::glob;
using detail::is_dir;
using detail::join_path;
using detail::Lister;
using detail::make_list;
using detail::parent_of;
using detail::relative_to;
using detail::replace_suffix;
using detail::Want;

std::string pass_dir(const std::string& dataset, const std::string& pass) {
  if (pass != "clean" && pass != "final") {
    fail(dataset, "unknown render pass '" + pass + "' (expected clean or final)");
  }
  return "frames_" + pass + "pass";
}

// One Scene Flow sub-collection: `sub` (FlyingThings3D/Monkaa/Driving), the pattern below the
// pass folder down to the image (e.g. "TRAIN/*/*/left/*.png").
void add_sceneflow_part(Lister& l, const std::string& sub, const std::string& pdir,
                        const std::string& pattern,
                        const std::vector<std::size_t>* keep_indices = nullptr) {
  const std::string base = join_path(join_path(l.root(), sub), pdir);
  if (!is_dir(base)) fail(l.dataset(), "folder not found: " + base);
  const std::vector<std::string> lefts = glob(base, pattern);
  if (lefts.empty()) fail(l.dataset(), "no images match " + join_path(base, pattern));
  const std::string disp_base = join_path(join_path(l.root(), sub), "disparity");
  std::vector<std::size_t> all;
  if (keep_indices == nullptr) {
    all.resize(lefts.size());
    for (std::size_t i = 0; i < all.size(); ++i) all[i] = i;
    keep_indices = &all;
  }
  for (const std::size_t i : *keep_indices) {
    const std::string& left = lefts[i];
    // .../<pdir>/<rest>/left/<frame>.png
    const std::string rel = relative_to(base, left);     // <rest>/left/<frame>.png
    const std::string frame = file_name_of(rel);         // <frame>.png
    const std::string rest = parent_of(parent_of(rel));  // <rest>
    const std::string stem = replace_suffix(frame, ".png", "");
    SampleFiles s;
    s.left = left;
    s.right = join_path(join_path(join_path(base, rest), "right"), frame);
    s.disp = join_path(join_path(join_path(disp_base, rest), "left"), stem + ".pfm");
    const std::string disp_right =
        join_path(join_path(join_path(disp_base, rest), "right"), stem + ".pfm");
    l.require("right image", left, s.right);
    l.require("ground truth", left, s.disp);
    if (io::file_exists(disp_right)) s.disp_right = disp_right;
    s.encoding = DispEncoding::Pfm;
    l.add(std::move(s));
  }
}

void warn_or_print(const std::function<void(const std::string&)>& warn, const std::string& msg) {
  if (warn) {
    warn(msg);
  } else {
    std::cerr << "warning: " << msg << std::endl;
  }
}

std::vector<std::string> read_lines(const std::string& path) {
  std::ifstream in(path);
  std::vector<std::string> out;
  std::string line;
  while (std::getline(in, line)) {
    while (!line.empty() && (line.back() == '\r' || line.back() == ' ' || line.back() == '\t')) {
      line.pop_back();
    }
    std::size_t b = 0;
    while (b < line.size() && (line[b] == ' ' || line[b] == '\t')) ++b;
    line = line.substr(b);
    if (!line.empty()) out.push_back(line);
  }
  return out;
}

}  // namespace

// ---- Scene Flow ------------------------------------------------------------------------------

std::unique_ptr<StereoDataset> make_sceneflow(const std::string& root, const std::string& pass,
                                              Split split) {
  const std::string name = "sceneflow";
  std::vector<std::string> passes = {pass};
  if (pass.empty()) passes = {"clean", "final"};
  std::vector<SampleFiles> all;
  for (const std::string& p : passes) {
    Lister l(name, root);
    l.require_root();
    const std::string pdir = pass_dir(name, p);
    if (split == Split::Test) {
      add_sceneflow_part(l, "FlyingThings3D", pdir, "TEST/*/*/left/*.png");
    } else {
      add_sceneflow_part(l, "FlyingThings3D", pdir, "TRAIN/*/*/left/*.png");
      add_sceneflow_part(l, "Monkaa", pdir, "*/left/*.png");
      add_sceneflow_part(l, "Driving", pdir, "*/*/*/left/*.png");
    }
    std::vector<SampleFiles> part =
        l.finish("FlyingThings3D|Monkaa|Driving/" + pdir + "/.../left/*.png");
    all.insert(all.end(), std::make_move_iterator(part.begin()),
               std::make_move_iterator(part.end()));
  }
  return make_list(name, false, std::move(all));
}

std::unique_ptr<StereoDataset> make_things_test(const std::string& root, const std::string& pass,
                                                bool subset) {
  const std::string name = "things";
  Lister l(name, root);
  l.require_root();
  const std::string pdir = pass_dir(name, pass);
  const std::string base = join_path(join_path(l.root(), "FlyingThings3D"), pdir);
  const std::string pattern = "TEST/*/*/left/*.png";
  if (subset) {
    if (!is_dir(base)) fail(name, "folder not found: " + base);
    const std::size_t n = glob(base, pattern).size();
    const std::vector<std::size_t> keep = things_validation_indices(n);
    add_sceneflow_part(l, "FlyingThings3D", pdir, pattern, &keep);
  } else {
    add_sceneflow_part(l, "FlyingThings3D", pdir, pattern);
  }
  return make_list(name, false, l.finish("FlyingThings3D/" + pdir + "/" + pattern));
}

// ---- KITTI -----------------------------------------------------------------------------------

std::unique_ptr<StereoDataset> make_kitti(const std::string& root, int year, Split split) {
  if (year != 2012 && year != 2015) {
    throw DatasetError("kitti: unknown year " + std::to_string(year) + " (expected 2012 or 2015)");
  }
  const std::string name = year == 2012 ? "kitti12" : "kitti15";
  const std::string l_dir = year == 2012 ? "colored_0" : "image_2";
  const std::string r_dir = year == 2012 ? "colored_1" : "image_3";
  const std::string gt_dir = year == 2012 ? "disp_occ" : "disp_occ_0";
  // The calibration download (data_scene_flow_calib / data_stereo_flow_calib) unpacks beside the
  // images: one file per frame, cameras 2 and 3 (the colour pair) rectified.
  const std::string calib_dir = year == 2012 ? "calib" : "calib_cam_to_cam";
  const std::string set = split == Split::Train ? "training" : "testing";
  Lister l(name, root);
  l.require_root();
  const std::string base = join_path(l.root(), set);
  for (const std::string& left : glob(base, l_dir + "/*_10.png")) {
    const std::string frame = file_name_of(left);
    SampleFiles s;
    s.left = left;
    s.right = join_path(join_path(base, r_dir), frame);
    l.require("right image", left, s.right);
    const std::string calib =
        join_path(join_path(base, calib_dir),
                  frame.substr(0, frame.size() - std::string("_10.png").size()) + ".txt");
    if (io::file_exists(calib)) s.calib = calib;
    if (split == Split::Train) {
      s.disp = join_path(join_path(base, gt_dir), frame);
      l.require("ground truth", left, s.disp);
      s.encoding = DispEncoding::Png16Kitti;
    }
    l.add(std::move(s));
  }
  return make_list(name, true, l.finish(set + "/" + l_dir + "/*_10.png"));
}

// ---- Middlebury ------------------------------------------------------------------------------

std::unique_ptr<StereoDataset> make_middlebury_eval3(
    const std::string& root, const std::string& res, Split split, bool official_only,
    bool evaluation, const std::function<void(const std::string&)>& warn) {
  if (res != "F" && res != "H" && res != "Q") {
    throw DatasetError("middlebury: unknown MiddEval3 resolution '" + res +
                       "' (expected F, H or Q)");
  }
  const std::string name = "middlebury_" + res;
  Lister l(name, root);
  l.require_root();
  const std::string set = (split == Split::Train ? "training" : "test") + res;
  const std::string base = join_path(join_path(l.root(), "MiddEval3"), set);
  if (!is_dir(base)) fail(name, "folder not found: " + base);
  std::vector<std::string> lefts = glob(base, "*/im0.png");

  if (split == Split::Train && official_only) {
    const std::string list = join_path(join_path(l.root(), "MiddEval3"), "official_train.txt");
    if (io::file_exists(list)) {
      const std::vector<std::string> names = read_lines(list);
      const std::set<std::string> wanted(names.begin(), names.end());
      std::set<std::string> found;
      std::vector<std::string> kept;
      for (const std::string& left : lefts) {
        const std::string scene = file_name_of(parent_of(left));
        if (wanted.count(scene) != 0) {
          kept.push_back(left);
          found.insert(scene);
        }
      }
      for (const std::string& scene : names) {
        if (found.count(scene) == 0) {
          fail(name, "scene '" + scene + "' of " + list + " not found (expected " +
                         join_path(join_path(base, scene), "im0.png") + ")");
        }
      }
      lefts = std::move(kept);
    } else {
      // Missing list: every scene of the folder is evaluated (the reference would fail on the
      // missing file); numbers are then not comparable with the official training set.
      warn_or_print(warn, name + ": " + list + " not found; evaluating all " +
                              std::to_string(lefts.size()) + " scenes of " + base);
    }
  }

  for (const std::string& left : lefts) {
    const std::string dir = parent_of(left);
    SampleFiles s;
    s.left = left;
    s.right = join_path(dir, "im1.png");
    l.require("right image", left, s.right);
    if (io::file_exists(join_path(dir, "calib.txt"))) s.calib = join_path(dir, "calib.txt");
    if (split == Split::Train) {
      s.disp = join_path(dir, "disp0GT.pfm");
      s.mask = join_path(dir, "mask0nocc.png");
      l.require("ground truth", left, s.disp);
      l.require("mask0nocc.png", left, s.mask);
      s.encoding = DispEncoding::Pfm;
      s.valid_nocc_only = !evaluation;
    }
    l.add(std::move(s));
  }
  return make_list(name, true, l.finish("MiddEval3/" + set + "/<scene>/im0.png"));
}

std::unique_ptr<StereoDataset> make_middlebury_collection(const std::string& root, int year) {
  if (year != 2005 && year != 2006 && year != 2014 && year != 2021) {
    throw DatasetError("middlebury: unknown collection " + std::to_string(year) +
                       " (expected 2005, 2006, 2014 or 2021)");
  }
  const std::string name = "middlebury_" + std::to_string(year);
  Lister l(name, root);
  l.require_root();
  const std::string base =
      join_path(l.root(), year == 2021 ? std::string("2021/data") : std::to_string(year));
  if (!is_dir(base)) fail(name, "folder not found: " + base);

  if (year == 2005 || year == 2006) {
    for (const std::string& scene : glob(base, "*", Want::Dirs)) {
      const std::string disp = join_path(scene, "disp1.png");
      const std::string disp_right = join_path(scene, "disp5.png");
      std::vector<std::string> lefts;
      if (io::file_exists(join_path(scene, "view1.png")))
        lefts.push_back(join_path(scene, "view1.png"));
      for (const std::string& v : glob(scene, "Illum*/Exp*/view1.png")) lefts.push_back(v);
      if (lefts.empty()) {
        fail(name, "no view1.png in " + scene + " (expected " + join_path(scene, "view1.png") +
                       " or " + join_path(scene, "Illum*/Exp*/view1.png") + ")");
      }
      for (const std::string& left : lefts) {
        SampleFiles s;
        s.left = left;
        s.right = join_path(parent_of(left), "view5.png");
        l.require("right image", left, s.right);
        s.disp = disp;
        l.require("ground truth", left, s.disp);
        if (io::file_exists(disp_right)) s.disp_right = disp_right;
        s.encoding = DispEncoding::Png8;
        l.add(std::move(s));
      }
    }
    return make_list(name, true,
                     l.finish(std::to_string(year) + "/<scene>/[Illum*/Exp*/]view1.png"));
  }

  for (const std::string& left : glob(base, "*/im0.png")) {
    const std::string dir = parent_of(left);
    const std::string disp = join_path(dir, "disp0.pfm");
    const std::string disp1 = join_path(dir, "disp1.pfm");
    l.require("ground truth", left, disp);
    std::vector<std::pair<std::string, std::string>> pairs;  // (left, right)
    const std::string im1 = join_path(dir, "im1.png");
    l.require("right image", left, im1);
    pairs.emplace_back(left, im1);
    if (year == 2014) {
      for (const char* v : {"im1E.png", "im1L.png"}) {
        if (io::file_exists(join_path(dir, v))) pairs.emplace_back(left, join_path(dir, v));
      }
    } else {
      for (int k = 0; k < 4; ++k) {
        const std::string amb = join_path(dir, "ambient/L0");
        const std::string l0 = join_path(amb, "im0e" + std::to_string(k) + ".png");
        if (!io::file_exists(l0)) continue;
        const std::string r0 = join_path(amb, "im1e" + std::to_string(k) + ".png");
        l.require("right image", l0, r0);
        pairs.emplace_back(l0, r0);
      }
    }
    for (const auto& pr : pairs) {
      SampleFiles s;
      s.left = pr.first;
      s.right = pr.second;
      s.disp = disp;
      if (io::file_exists(disp1)) s.disp_right = disp1;
      if (io::file_exists(join_path(dir, "calib.txt"))) s.calib = join_path(dir, "calib.txt");
      s.encoding = DispEncoding::Pfm;
      l.add(std::move(s));
    }
  }
  return make_list(name, true,
                   l.finish((year == 2021 ? std::string("2021/data") : std::string("2014")) +
                            "/<scene>/im0.png"));
}

// ---- ETH3D -----------------------------------------------------------------------------------

std::unique_ptr<StereoDataset> make_eth3d(const std::string& root, Split split) {
  const std::string name = "eth3d";
  Lister l(name, root);
  l.require_root();
  const std::string set = split == Split::Train ? "two_view_training" : "two_view_testing";
  const std::string gt_base = join_path(l.root(), "two_view_training_gt");
  for (const std::string& left : glob(join_path(l.root(), set), "*/im0.png")) {
    const std::string dir = parent_of(left);
    const std::string scene = file_name_of(dir);
    SampleFiles s;
    s.left = left;
    s.right = join_path(dir, "im1.png");
    l.require("right image", left, s.right);
    if (io::file_exists(join_path(dir, "calib.txt"))) s.calib = join_path(dir, "calib.txt");
    if (split == Split::Train) {
      s.disp = join_path(join_path(gt_base, scene), "disp0GT.pfm");
      l.require("ground truth", left, s.disp);
      const std::string mask = join_path(join_path(gt_base, scene), "mask0nocc.png");
      if (io::file_exists(mask)) s.mask = mask;
      s.encoding = DispEncoding::Pfm;
    }
    l.add(std::move(s));
  }
  return make_list(name, true, l.finish(set + "/<scene>/im0.png"));
}

}  // namespace defom::data
