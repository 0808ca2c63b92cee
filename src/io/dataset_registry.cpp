#include "io/dataset_registry.h"

namespace defom {

const std::vector<DatasetInfo>& dataset_registry() {
  // clang-format off
  static const std::vector<DatasetInfo> rows = {
      // name              root key          folder                trains evaluates submission
      {"sceneflow",        "sceneflow",      "SceneFlow",          true,  false, ""},
      {"things",           "sceneflow",      "SceneFlow",          false, true,  ""},
      {"kitti12",          "kitti12",        "KITTI12",            true,  true,  "kitti"},
      {"kitti15",          "kitti15",        "KITTI15",            true,  true,  "kitti"},
      {"eth3d",            "eth3d",          "ETH3D",              true,  true,  "eth3d"},
      // "middlebury" is middlebury_<eval.middlebury_res>.
      {"middlebury",       "middlebury",     "Middlebury",         false, true,  "middlebury"},
      {"middlebury_F",     "middlebury",     "Middlebury",         true,  true,  "middlebury"},
      {"middlebury_H",     "middlebury",     "Middlebury",         true,  true,  "middlebury"},
      {"middlebury_Q",     "middlebury",     "Middlebury",         true,  true,  "middlebury"},
      {"middlebury_2005",  "middlebury",     "Middlebury",         true,  false, ""},
      {"middlebury_2006",  "middlebury",     "Middlebury",         true,  false, ""},
      {"middlebury_2014",  "middlebury",     "Middlebury",         true,  false, ""},
      {"middlebury_2021",  "middlebury",     "Middlebury",         true,  false, ""},
      {"sintel_stereo",    "sintel_stereo",  "SintelStereo",       true,  false, ""},
      {"falling_things",   "falling_things", "FallingThings",      true,  false, ""},
      {"tartan_air",       "tartan_air",     "TartanAir",          true,  false, ""},
      {"carla_highres",    "carla_highres",  "HRVS/carla-highres", true,  false, ""},
      {"irs",              "irs",            "IRSDataset",         true,  false, ""},
      {"crestereo",        "crestereo",      "CreStereo",          true,  false, ""},
      {"instereo2k",       "instereo2k",     "InStereo2K",         true,  false, ""},
      {"booster",          "booster",        "Booster_Dataset",    true,  false, ""},
      {"3dkenburns",       "3dkenburns",     "3dkenburns",         true,  false, ""},
      {"vkitti2",          "vkitti2",        "VKITTI2",            true,  false, ""},
  };
  // clang-format on
  return rows;
}

const DatasetInfo* find_dataset(const std::string& name) {
  for (const DatasetInfo& d : dataset_registry())
    if (name == d.name) return &d;
  return nullptr;
}

}  // namespace defom
