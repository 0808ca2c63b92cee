// Listing of every benchmark dataset in its exact layout (fake trees of 16x24 images), decoding
// through the listing, right-view ground truth, the listing errors, names and the training mix.
// The fine-tuning sets: test_datasets_finetune.cpp.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <set>

#include "data/numpy_random.h"
#include "datasets_test_util.h"

namespace defom::data {
namespace {

using testing::at;
using testing::expect_dataset_error;
using testing::expect_disp;
using testing::kH;
using testing::known_disp;
using testing::kW;
using testing::TempTree;

std::vector<std::string> lefts_of(const StereoDataset& ds) {
  std::vector<std::string> out;
  for (std::size_t i = 0; i < ds.size(); ++i) out.push_back(ds.sample(i).left);
  return out;
}

void expect_sorted(const StereoDataset& ds) {
  const auto l = lefts_of(ds);
  EXPECT_TRUE(std::is_sorted(l.begin(), l.end())) << ds.name();
}

// ---- Scene Flow ------------------------------------------------------------------------------

// One Scene Flow sample: <sub>/frames_<pass>pass/<rest>/{left,right}/<frame>.png and
// <sub>/disparity/<rest>/{left,right}/<frame>.pfm.
void sf_sample(const TempTree& t, const std::string& sub, const std::string& pass,
               const std::string& rest, const std::string& frame, float offset = 0.0f) {
  const std::string p = "SceneFlow/" + sub + "/frames_" + pass + "pass/" + rest;
  t.image(p + "/left/" + frame + ".png", 1);
  t.image(p + "/right/" + frame + ".png", 2);
  const std::string d = "SceneFlow/" + sub + "/disparity/" + rest;
  t.pfm(d + "/left/" + frame + ".pfm", known_disp(offset));
  t.pfm(d + "/right/" + frame + ".pfm", known_disp(offset + 1.0f));
}

void sceneflow_tree(const TempTree& t) {
  for (const char* pass : {"clean", "final"}) {
    sf_sample(t, "FlyingThings3D", pass, "TRAIN/B/0001", "0010", 3.0f);
    sf_sample(t, "FlyingThings3D", pass, "TRAIN/A/0000", "0007", 2.0f);
    sf_sample(t, "FlyingThings3D", pass, "TRAIN/A/0000", "0006", 1.0f);
    sf_sample(t, "FlyingThings3D", pass, "TEST/A/0000", "0006", 5.0f);
    sf_sample(t, "FlyingThings3D", pass, "TEST/C/0149", "0015", 6.0f);
    sf_sample(t, "Monkaa", pass, "a_rain_of_stones_x2", "0000", 7.0f);
    sf_sample(t, "Driving", pass, "15mm_focallength/scene_forwards/fast", "0001", 8.0f);
  }
}

TEST(SceneFlow, TrainingListsThingsTrainMonkaaDrivingPerPass) {
  TempTree t;
  sceneflow_tree(t);
  const std::string root = t.path("SceneFlow");
  auto clean = make_sceneflow(root, "clean");
  EXPECT_EQ(clean->name(), "sceneflow");
  EXPECT_FALSE(clean->sparse());
  ASSERT_EQ(clean->size(), 5u);
  expect_sorted(*clean);
  const std::vector<std::string> expected = {
      root + "/Driving/frames_cleanpass/15mm_focallength/scene_forwards/fast/left/0001.png",
      root + "/FlyingThings3D/frames_cleanpass/TRAIN/A/0000/left/0006.png",
      root + "/FlyingThings3D/frames_cleanpass/TRAIN/A/0000/left/0007.png",
      root + "/FlyingThings3D/frames_cleanpass/TRAIN/B/0001/left/0010.png",
      root + "/Monkaa/frames_cleanpass/a_rain_of_stones_x2/left/0000.png"};
  EXPECT_EQ(lefts_of(*clean), expected);
  const SampleFiles& f = clean->sample(1);
  EXPECT_EQ(f.right, root + "/FlyingThings3D/frames_cleanpass/TRAIN/A/0000/right/0006.png");
  EXPECT_EQ(f.disp, root + "/FlyingThings3D/disparity/TRAIN/A/0000/left/0006.pfm");
  EXPECT_EQ(f.disp_right, root + "/FlyingThings3D/disparity/TRAIN/A/0000/right/0006.pfm");
  EXPECT_EQ(f.encoding, DispEncoding::Pfm);
  EXPECT_EQ(f.dataset, "sceneflow");
  EXPECT_FALSE(f.sparse);

  const StereoSample s = clean->load(1);
  expect_disp(s, known_disp(1.0f));
  EXPECT_LE(cv::norm(s.disp_right, known_disp(2.0f), cv::NORM_INF), 1e-6);
  EXPECT_EQ(cv::countNonZero(s.valid), kW * kH);

  auto both = make_sceneflow(root);
  ASSERT_EQ(both->size(), 10u);
  for (std::size_t i = 0; i < 5; ++i) {
    EXPECT_NE(both->sample(i).left.find("frames_cleanpass"), std::string::npos);
    EXPECT_NE(both->sample(i + 5).left.find("frames_finalpass"), std::string::npos);
  }
  auto test = make_sceneflow(root, "final", Split::Test);
  ASSERT_EQ(test->size(), 2u);
  EXPECT_NE(test->sample(0).left.find("/TEST/A/0000/left/0006.png"), std::string::npos);
}

TEST(SceneFlow, ListingErrors) {
  TempTree t;
  sceneflow_tree(t);
  const std::string root = t.path("SceneFlow");
  expect_dataset_error([&] { make_sceneflow(t.path("nowhere")); },
                       {"sceneflow: dataset root not found: " + t.path("nowhere")});
  expect_dataset_error([&] { make_sceneflow(root, "albedo"); }, {"unknown render pass 'albedo'"});

  t.remove("SceneFlow/FlyingThings3D/frames_cleanpass/TRAIN/A/0000/right/0007.png");
  expect_dataset_error([&] { make_sceneflow(root, "clean"); },
                       {"sceneflow: no right image for " + root +
                        "/FlyingThings3D/frames_cleanpass/TRAIN/A/0000/left/0007.png (expected " +
                        root + "/FlyingThings3D/frames_cleanpass/TRAIN/A/0000/right/0007.png)"});
  // The final pass is unaffected.
  EXPECT_EQ(make_sceneflow(root, "final")->size(), 5u);

  t.remove("SceneFlow/Monkaa/disparity/a_rain_of_stones_x2/left/0000.pfm");
  expect_dataset_error([&] { make_sceneflow(root, "final"); },
                       {"sceneflow: no ground truth for", "Monkaa/frames_finalpass",
                        "Monkaa/disparity/a_rain_of_stones_x2/left/0000.pfm"});

  // A missing right-view disparity is not an error: the sample has none.
  t.remove("SceneFlow/Driving/disparity/15mm_focallength/scene_forwards/fast/right/0001.pfm");
  auto test = make_sceneflow(root, "final", Split::Test);  // TEST unaffected
  EXPECT_EQ(test->size(), 2u);

  t.pfm("SceneFlow/Monkaa/disparity/a_rain_of_stones_x2/left/0000.pfm", known_disp());
  auto fin = make_sceneflow(root, "final");
  ASSERT_EQ(fin->size(), 5u);
  EXPECT_TRUE(fin->sample(0).disp_right.empty());  // the Driving sample
  EXPECT_FALSE(fin->sample(1).disp_right.empty());
  std::filesystem::remove_all(t.path("SceneFlow/Driving/frames_finalpass"));
  expect_dataset_error([&] { make_sceneflow(root, "final"); },
                       {"sceneflow: folder not found: " + root + "/Driving/frames_finalpass"});
}

TEST(SceneFlow, ThingsValidationSubsetOfSortedTestListing) {
  TempTree t;
  // 450 TEST images (listing only: placeholder files), in two sequences.
  std::vector<std::string> lefts;
  for (int i = 0; i < 450; ++i) {
    char frame[16];
    std::snprintf(frame, sizeof frame, "%04d", i % 300);
    const std::string seq = i < 300 ? "TEST/A/0000" : "TEST/B/0007";
    const std::string base = "SceneFlow/FlyingThings3D/frames_finalpass/" + seq;
    t.touch(base + "/left/" + frame + ".png");
    t.touch(base + "/right/" + frame + ".png");
    t.touch("SceneFlow/FlyingThings3D/disparity/" + seq + "/left/" + frame + ".pfm");
    lefts.push_back(t.path(base + "/left/" + frame + ".png"));
  }
  std::sort(lefts.begin(), lefts.end());
  auto things = make_things_test(t.path("SceneFlow"));
  EXPECT_EQ(things->name(), "things");
  ASSERT_EQ(things->size(), 400u);
  const auto keep = things_validation_indices(450);
  for (std::size_t k = 0; k < keep.size(); ++k) {
    ASSERT_EQ(things->sample(k).left, lefts[keep[k]]) << k;
  }
  EXPECT_EQ(make_things_test(t.path("SceneFlow"), "final", false)->size(), 450u);
  // Via the configuration.
  DataConfig data;
  data.datasets_root = t.root();
  EXPECT_EQ(make_eval_dataset("things", data)->size(), 400u);
}

TEST(SceneFlow, ThingsSmallListingKeepsAll) {
  TempTree t;
  sceneflow_tree(t);
  auto things = make_things_test(t.path("SceneFlow"));
  ASSERT_EQ(things->size(), 2u);
  EXPECT_NE(things->sample(0).left.find("frames_finalpass/TEST/A/0000/left/0006.png"),
            std::string::npos);
  expect_disp(things->load(1), known_disp(6.0f));
}

// ---- KITTI -----------------------------------------------------------------------------------

void kitti_tree(const TempTree& t, const std::string& dir, const std::string& l,
                const std::string& r, const std::string& gt) {
  for (int i : {1, 0}) {
    const std::string frame = "00000" + std::to_string(i) + "_10.png";
    t.image(dir + "/training/" + l + "/" + frame, i);
    t.image(dir + "/training/" + r + "/" + frame, i + 1);
    cv::Mat d = known_disp(static_cast<float>(i));
    d.at<float>(0, 0) = 0.0f;
    t.png16(dir + "/training/" + gt + "/" + frame, d, 256.0);
    t.image(dir + "/testing/" + l + "/" + frame, i);
    t.image(dir + "/testing/" + r + "/" + frame, i);
  }
  t.image(dir + "/training/" + l + "/000000_11.png", 0);  // not a _10 frame: ignored
}

TEST(Kitti, Kitti15AndKitti12) {
  TempTree t;
  kitti_tree(t, "KITTI15", "image_2", "image_3", "disp_occ_0");
  kitti_tree(t, "KITTI12", "colored_0", "colored_1", "disp_occ");
  for (int year : {2015, 2012}) {
    const std::string dir = year == 2015 ? "KITTI15" : "KITTI12";
    auto ds = make_kitti(t.path(dir), year);
    EXPECT_EQ(ds->name(), year == 2015 ? "kitti15" : "kitti12");
    EXPECT_TRUE(ds->sparse());
    ASSERT_EQ(ds->size(), 2u);
    expect_sorted(*ds);
    const std::string l = year == 2015 ? "image_2" : "colored_0";
    EXPECT_EQ(ds->sample(0).left, t.path(dir + "/training/" + l + "/000000_10.png"));
    EXPECT_TRUE(ds->sample(0).disp_right.empty());
    EXPECT_TRUE(ds->sample(0).sparse);
    const StereoSample s = ds->load(1);
    cv::Mat d = known_disp(1.0f);
    d.at<float>(0, 0) = 0.0f;
    expect_disp(s, d);
    EXPECT_EQ(at(s.valid, 0, 0), 0.0f);
    EXPECT_EQ(cv::countNonZero(s.valid), kW * kH - 1);

    auto test = make_kitti(t.path(dir), year, Split::Test);
    ASSERT_EQ(test->size(), 2u);
    EXPECT_TRUE(test->sample(0).disp.empty());
    EXPECT_TRUE(test->load(0).disp.empty());
  }
}

TEST(Kitti, ListingErrors) {
  TempTree t;
  kitti_tree(t, "KITTI15", "image_2", "image_3", "disp_occ_0");
  const std::string root = t.path("KITTI15");
  expect_dataset_error([&] { make_kitti(t.path("KITTI"), 2015); },
                       {"kitti15: dataset root not found: " + t.path("KITTI")});
  t.remove("KITTI15/training/image_3/000000_10.png");
  expect_dataset_error(
      [&] { make_kitti(root, 2015); },
      {"kitti15: no right image for " + root + "/training/image_2/000000_10.png (expected " + root +
       "/training/image_3/000000_10.png)"});
  t.image("KITTI15/training/image_3/000000_10.png", 0);
  t.remove("KITTI15/training/disp_occ_0/000001_10.png");
  expect_dataset_error([&] { make_kitti(root, 2015); },
                       {"kitti15: no ground truth for " + root + "/training/image_2/000001_10.png",
                        root + "/training/disp_occ_0/000001_10.png"});
  // The test split needs no ground truth.
  EXPECT_EQ(make_kitti(root, 2015, Split::Test)->size(), 2u);
  t.mkdir("empty");
  expect_dataset_error([&] { make_kitti(t.path("empty"), 2012); },
                       {"kitti12: no samples found under " + t.path("empty")});
  EXPECT_THROW(make_kitti(root, 2013), DatasetError);
}

TEST(Kitti, FollowsSymlinksAndSkipsHiddenFiles) {
  TempTree t;
  kitti_tree(t, "real/KITTI15", "image_2", "image_3", "disp_occ_0");
  std::filesystem::create_directory_symlink(t.path("real/KITTI15"), t.path("KITTI15"));
  // A symlinked left image of a third frame, with real right image and ground truth.
  t.image("elsewhere/000002_10.png", 5);
  std::filesystem::create_symlink(t.path("elsewhere/000002_10.png"),
                                  t.path("real/KITTI15/training/image_2/000002_10.png"));
  t.image("real/KITTI15/training/image_3/000002_10.png", 6);
  t.png16("real/KITTI15/training/disp_occ_0/000002_10.png", known_disp(), 256.0);
  t.image("real/KITTI15/training/image_2/.000003_10.png", 0);  // hidden: ignored, as glob does
  auto ds = make_kitti(t.path("KITTI15"), 2015);
  ASSERT_EQ(ds->size(), 3u);
  EXPECT_EQ(ds->sample(2).left, t.path("KITTI15/training/image_2/000002_10.png"));
  expect_disp(ds->load(2), known_disp());
}

TEST(Kitti, SizeMismatchAndCorruptGroundTruthOnLoad) {
  TempTree t;
  kitti_tree(t, "KITTI15", "image_2", "image_3", "disp_occ_0");
  const std::string root = t.path("KITTI15");
  t.png16("KITTI15/training/disp_occ_0/000000_10.png", known_disp(0.0f, 20, 12), 256.0);
  t.text("KITTI15/training/disp_occ_0/000001_10.png", "corrupt");
  auto ds = make_kitti(root, 2015);
  expect_dataset_error([&] { ds->load(0); },
                       {"kitti15: size mismatch", root + "/training/image_2/000000_10.png", "24x16",
                        root + "/training/disp_occ_0/000000_10.png", "20x12"});
  expect_dataset_error([&] { ds->load(1); },
                       {"kitti15: ", root + "/training/disp_occ_0/000001_10.png"});
  expect_dataset_error([&] { ds->load(2); }, {"kitti15: sample index 2 out of range"});
}

// ---- Middlebury ------------------------------------------------------------------------------

void middeval3_scene(const TempTree& t, const std::string& set, const std::string& scene,
                     float off) {
  const std::string d = "Middlebury/MiddEval3/" + set + "/" + scene;
  t.image(d + "/im0.png", 1);
  t.image(d + "/im1.png", 2);
  if (set.rfind("training", 0) == 0) {
    cv::Mat disp = known_disp(off);
    disp.at<float>(0, 0) = std::numeric_limits<float>::infinity();
    t.pfm(d + "/disp0GT.pfm", disp);
    cv::Mat mask(kH, kW, CV_8UC1, cv::Scalar(255));
    mask.at<uchar>(1, 1) = 128;
    t.png8(d + "/mask0nocc.png", mask);
  }
}

TEST(Middlebury, MiddEval3TrainingEvaluationAndTest) {
  TempTree t;
  for (const char* s : {"Motorcycle", "Adirondack", "Jadeplant"})
    middeval3_scene(t, "trainingH", s, 1.0f);
  middeval3_scene(t, "testH", "Australia", 0.0f);
  t.text("Middlebury/MiddEval3/official_train.txt", "Adirondack\r\nMotorcycle\n\n");
  const std::string root = t.path("Middlebury");

  auto train = make_middlebury_eval3(root, "H");
  EXPECT_EQ(train->name(), "middlebury_H");
  EXPECT_TRUE(train->sparse());
  ASSERT_EQ(train->size(), 3u);
  expect_sorted(*train);
  EXPECT_EQ(train->sample(0).left, root + "/MiddEval3/trainingH/Adirondack/im0.png");
  EXPECT_EQ(train->sample(0).mask, root + "/MiddEval3/trainingH/Adirondack/mask0nocc.png");
  EXPECT_TRUE(train->sample(0).valid_nocc_only);
  StereoSample s = train->load(0);
  EXPECT_EQ(at(s.disp, 3, 3), 1.0f + 1.5f + 0.75f + 1.0f);
  EXPECT_EQ(at(s.valid, 0, 0), 0.0f);  // inf
  EXPECT_EQ(at(s.valid, 1, 1), 0.0f);  // occluded (training: valid = mask0nocc == 255)
  EXPECT_EQ(cv::countNonZero(s.valid), kW * kH - 2);
  EXPECT_EQ(at(s.mask, 1, 1), 128.0f);

  std::vector<std::string> warnings;
  DatasetOptions opts;
  opts.evaluation = true;
  opts.middlebury_res = defom::MiddleburyRes::H;
  opts.warn = [&](const std::string& w) { warnings.push_back(w); };
  DataConfig data;
  data.datasets_root = t.root();
  auto eval = make_dataset("middlebury", data, opts);
  ASSERT_EQ(eval->size(), 2u);
  EXPECT_EQ(eval->sample(0).left, root + "/MiddEval3/trainingH/Adirondack/im0.png");
  EXPECT_EQ(eval->sample(1).left, root + "/MiddEval3/trainingH/Motorcycle/im0.png");
  EXPECT_FALSE(eval->sample(0).valid_nocc_only);
  s = eval->load(0);
  EXPECT_EQ(at(s.valid, 1, 1), 1.0f);  // evaluation keeps occluded pixels; mask tells them
  EXPECT_EQ(cv::countNonZero(s.valid), kW * kH - 1);
  EXPECT_TRUE(warnings.empty());

  t.remove("Middlebury/MiddEval3/official_train.txt");
  EXPECT_EQ(make_dataset("middlebury_H", data, opts)->size(), 3u);
  ASSERT_EQ(warnings.size(), 1u);
  EXPECT_NE(warnings[0].find("official_train.txt not found"), std::string::npos);

  t.text("Middlebury/MiddEval3/official_train.txt", "Adirondack\nPlaytable\n");
  expect_dataset_error([&] { make_dataset("middlebury_H", data, opts); },
                       {"middlebury_H: scene 'Playtable'", "official_train.txt"});

  auto test = make_middlebury_eval3(root, "H", Split::Test);
  ASSERT_EQ(test->size(), 1u);
  EXPECT_TRUE(test->sample(0).disp.empty());

  expect_dataset_error([&] { make_middlebury_eval3(root, "F"); },
                       {"middlebury_F: folder not found: " + root + "/MiddEval3/trainingF"});
  t.remove("Middlebury/MiddEval3/trainingH/Jadeplant/mask0nocc.png");
  expect_dataset_error([&] { make_middlebury_eval3(root, "H"); },
                       {"middlebury_H: no mask0nocc.png for", "Jadeplant/im0.png"});
  t.remove("Middlebury/MiddEval3/trainingH/Jadeplant/disp0GT.pfm");
  expect_dataset_error([&] { make_middlebury_eval3(root, "H"); },
                       {"middlebury_H: no ground truth for", "Jadeplant/disp0GT.pfm"});
  t.remove("Middlebury/MiddEval3/trainingH/Jadeplant/im1.png");
  expect_dataset_error([&] { make_middlebury_eval3(root, "H"); },
                       {"middlebury_H: no right image for", "Jadeplant/im1.png"});
}

TEST(Middlebury, Collections2005And2006WithIlluminationVariants) {
  TempTree t;
  for (const char* year : {"2005", "2006"}) {
    const std::string art = std::string("Middlebury/") + year + "/Art";
    cv::Mat d(kH, kW, CV_8UC1, cv::Scalar(40));
    d.at<uchar>(2, 2) = 0;
    t.png8(art + "/disp1.png", d);
    t.png8(art + "/disp5.png", cv::Mat(kH, kW, CV_8UC1, cv::Scalar(41)));
    t.image(art + "/view1.png", 1);
    t.image(art + "/view5.png", 2);
    for (const char* v : {"Illum1/Exp0", "Illum2/Exp1"}) {
      t.image(art + "/" + v + "/view1.png", 3);
      t.image(art + "/" + v + "/view5.png", 4);
    }
    const std::string books = std::string("Middlebury/") + year + "/Books";
    t.png8(books + "/disp1.png", cv::Mat(kH, kW, CV_8UC1, cv::Scalar(30)));
    t.image(books + "/Illum1/Exp0/view1.png", 1);
    t.image(books + "/Illum1/Exp0/view5.png", 2);
  }
  const std::string root = t.path("Middlebury");
  for (int year : {2005, 2006}) {
    auto ds = make_middlebury_collection(root, year);
    const std::string y = std::to_string(year);
    EXPECT_EQ(ds->name(), "middlebury_" + y);
    EXPECT_TRUE(ds->sparse());
    ASSERT_EQ(ds->size(), 4u);
    const std::vector<std::string> expected = {root + "/" + y + "/Art/Illum1/Exp0/view1.png",
                                               root + "/" + y + "/Art/Illum2/Exp1/view1.png",
                                               root + "/" + y + "/Art/view1.png",
                                               root + "/" + y + "/Books/Illum1/Exp0/view1.png"};
    EXPECT_EQ(lefts_of(*ds), expected);
    EXPECT_EQ(ds->sample(0).right, root + "/" + y + "/Art/Illum1/Exp0/view5.png");
    EXPECT_EQ(ds->sample(0).disp, root + "/" + y + "/Art/disp1.png");
    EXPECT_EQ(ds->sample(0).disp_right, root + "/" + y + "/Art/disp5.png");
    EXPECT_TRUE(ds->sample(3).disp_right.empty());
    const StereoSample s = ds->load(1);
    EXPECT_EQ(at(s.disp, 0, 0), 40.0f);
    EXPECT_EQ(at(s.disp_right, 0, 0), 41.0f);
    EXPECT_EQ(cv::countNonZero(s.valid), kW * kH - 1);
  }
  t.remove("Middlebury/2005/Art/Illum2/Exp1/view5.png");
  expect_dataset_error(
      [&] { make_middlebury_collection(root, 2005); },
      {"middlebury_2005: no right image for " + root + "/2005/Art/Illum2/Exp1/view1.png"});
  t.remove("Middlebury/2006/Books/disp1.png");
  expect_dataset_error([&] { make_middlebury_collection(root, 2006); },
                       {"middlebury_2006: no ground truth for", root + "/2006/Books/disp1.png"});
  t.mkdir("Middlebury/2006/Empty");
  t.png8("Middlebury/2006/Books/disp1.png", cv::Mat(kH, kW, CV_8UC1, cv::Scalar(30)));
  expect_dataset_error([&] { make_middlebury_collection(root, 2006); },
                       {"middlebury_2006: no view1.png in " + root + "/2006/Empty"});
  expect_dataset_error([&] { make_middlebury_collection(root, 2014); },
                       {"middlebury_2014: folder not found: " + root + "/2014"});
}

TEST(Middlebury, Collections2014And2021) {
  TempTree t;
  const std::string a = "Middlebury/2014/Adirondack-perfect";
  t.image(a + "/im0.png", 1);
  for (const char* r : {"im1.png", "im1E.png", "im1L.png"}) t.image(a + "/" + r, 2);
  t.pfm(a + "/disp0.pfm", known_disp());
  t.pfm(a + "/disp1.pfm", known_disp(1.0f));
  const std::string b = "Middlebury/2014/Backpack-imperfect";
  t.image(b + "/im0.png", 1);
  t.image(b + "/im1.png", 2);
  t.pfm(b + "/disp0.pfm", known_disp());
  const std::string c = "Middlebury/2021/data/artroom1";
  t.image(c + "/im0.png", 1);
  t.image(c + "/im1.png", 2);
  t.pfm(c + "/disp0.pfm", known_disp(2.0f));
  t.pfm(c + "/disp1.pfm", known_disp(3.0f));
  for (const char* k : {"0", "2"}) {
    t.image(c + "/ambient/L0/im0e" + k + ".png", 5);
    t.image(c + "/ambient/L0/im1e" + k + ".png", 6);
  }
  t.image(c + "/ambient/L1/im0e0.png", 5);  // only L0 is used
  const std::string root = t.path("Middlebury");

  auto m14 = make_middlebury_collection(root, 2014);
  ASSERT_EQ(m14->size(), 4u);
  EXPECT_EQ(m14->sample(0).right, root + "/2014/Adirondack-perfect/im1.png");
  EXPECT_EQ(m14->sample(1).right, root + "/2014/Adirondack-perfect/im1E.png");
  EXPECT_EQ(m14->sample(2).right, root + "/2014/Adirondack-perfect/im1L.png");
  EXPECT_EQ(m14->sample(2).disp, root + "/2014/Adirondack-perfect/disp0.pfm");
  EXPECT_EQ(m14->sample(2).disp_right, root + "/2014/Adirondack-perfect/disp1.pfm");
  EXPECT_TRUE(m14->sample(3).disp_right.empty());
  EXPECT_TRUE(m14->sparse());
  expect_disp(m14->load(1), known_disp());

  auto m21 = make_middlebury_collection(root, 2021);
  ASSERT_EQ(m21->size(), 3u);
  EXPECT_EQ(m21->sample(0).left, root + "/2021/data/artroom1/ambient/L0/im0e0.png");
  EXPECT_EQ(m21->sample(0).right, root + "/2021/data/artroom1/ambient/L0/im1e0.png");
  EXPECT_EQ(m21->sample(1).left, root + "/2021/data/artroom1/ambient/L0/im0e2.png");
  EXPECT_EQ(m21->sample(2).left, root + "/2021/data/artroom1/im0.png");
  for (std::size_t i = 0; i < 3; ++i)
    EXPECT_EQ(m21->sample(i).disp, root + "/2021/data/artroom1/disp0.pfm");
  const StereoSample s = m21->load(0);
  expect_disp(s, known_disp(2.0f));
  EXPECT_LE(cv::norm(s.disp_right, known_disp(3.0f), cv::NORM_INF), 1e-6);

  t.remove(c + "/ambient/L0/im1e2.png");
  expect_dataset_error(
      [&] { make_middlebury_collection(root, 2021); },
      {"middlebury_2021: no right image for " + root + "/2021/data/artroom1/ambient/L0/im0e2.png"});
  t.remove(b + "/disp0.pfm");
  expect_dataset_error([&] { make_middlebury_collection(root, 2014); },
                       {"middlebury_2014: no ground truth for", "Backpack-imperfect/im0.png"});
}

// ---- ETH3D -----------------------------------------------------------------------------------

TEST(Eth3d, TrainingWithOptionalMaskAndTest) {
  TempTree t;
  for (const char* s : {"playground_1l", "delivery_area_1l"}) {
    t.image(std::string("ETH3D/two_view_training/") + s + "/im0.png", 1);
    t.image(std::string("ETH3D/two_view_training/") + s + "/im1.png", 2);
    cv::Mat d = known_disp();
    d.at<float>(4, 5) = std::numeric_limits<float>::infinity();
    t.pfm(std::string("ETH3D/two_view_training_gt/") + s + "/disp0GT.pfm", d);
  }
  t.png8("ETH3D/two_view_training_gt/delivery_area_1l/mask0nocc.png",
         cv::Mat(kH, kW, CV_8UC1, cv::Scalar(255)));
  t.image("ETH3D/two_view_testing/lakeside_1l/im0.png", 1);
  t.image("ETH3D/two_view_testing/lakeside_1l/im1.png", 2);
  const std::string root = t.path("ETH3D");
  auto ds = make_eth3d(root);
  EXPECT_EQ(ds->name(), "eth3d");
  EXPECT_TRUE(ds->sparse());
  ASSERT_EQ(ds->size(), 2u);
  EXPECT_EQ(ds->sample(0).left, root + "/two_view_training/delivery_area_1l/im0.png");
  EXPECT_EQ(ds->sample(0).disp, root + "/two_view_training_gt/delivery_area_1l/disp0GT.pfm");
  EXPECT_EQ(ds->sample(0).mask, root + "/two_view_training_gt/delivery_area_1l/mask0nocc.png");
  EXPECT_TRUE(ds->sample(1).mask.empty());
  const StereoSample s = ds->load(0);
  EXPECT_EQ(at(s.valid, 4, 5), 0.0f);
  EXPECT_EQ(cv::countNonZero(s.valid), kW * kH - 1);
  EXPECT_EQ(at(s.mask, 0, 0), 255.0f);
  auto test = make_eth3d(root, Split::Test);
  ASSERT_EQ(test->size(), 1u);
  EXPECT_TRUE(test->sample(0).disp.empty());
  t.remove("ETH3D/two_view_training_gt/playground_1l/disp0GT.pfm");
  expect_dataset_error([&] { make_eth3d(root); },
                       {"eth3d: no ground truth for " + root +
                        "/two_view_training/playground_1l/im0.png (expected " + root +
                        "/two_view_training_gt/playground_1l/disp0GT.pfm)"});
}

// ---- by name and the training mix ------------------------------------------------------------

TEST(ByName, EveryConfigNameHasARootAndUnknownNamesFail) {
  for (const auto& n : known_train_datasets()) EXPECT_NO_THROW(dataset_root_key(n)) << n;
  for (const auto& n : known_eval_datasets()) EXPECT_NO_THROW(dataset_root_key(n)) << n;
  EXPECT_EQ(default_dataset_folder("things"), "SceneFlow");
  EXPECT_EQ(dataset_root_key("middlebury_2014"), "middlebury");
  DataConfig data;
  data.datasets_root = "/data/";
  EXPECT_EQ(resolve_dataset_root("kitti15", data), "/data/KITTI15");
  data.roots["middlebury"] = "/mb";
  EXPECT_EQ(resolve_dataset_root("middlebury_H", data), "/mb");
  expect_dataset_error([&] { make_dataset("kitti2015", data); }, {"unknown dataset 'kitti2015'"});
  // A missing root names the dataset and the resolved root.
  data.datasets_root = "/nonexistent_defom_root";
  for (const auto& n : known_train_datasets()) {
    expect_dataset_error([&] { make_dataset(n, data); }, {"dataset root not found"});
  }
}

TEST(ByName, RootsOverrideAndDefaults) {
  TempTree t;
  kitti_tree(t, "elsewhere/k15", "image_2", "image_3", "disp_occ_0");
  kitti_tree(t, "KITTI12", "colored_0", "colored_1", "disp_occ");
  DataConfig data;
  data.datasets_root = t.root();
  data.roots["kitti15"] = t.path("elsewhere/k15");
  EXPECT_EQ(make_dataset("kitti15", data)->size(), 2u);
  EXPECT_EQ(make_eval_dataset("kitti12", data)->size(), 2u);
  DatasetOptions test;
  test.split = Split::Test;
  EXPECT_TRUE(make_dataset("kitti12", data, test)->sample(0).disp.empty());
}

TEST(TrainingMix, FoldsSceneFlowPassesAndPerSampleSparse) {
  TempTree t;
  sceneflow_tree(t);
  kitti_tree(t, "KITTI15", "image_2", "image_3", "disp_occ_0");
  DataConfig data;
  data.datasets_root = t.root();
  auto mix = make_training_mix({"sceneflow", "kitti15"}, {2, 3}, data);
  // clean*2 + final*2 (5 each) + kitti15*3 (2).
  ASSERT_EQ(mix->size(), 26u);
  EXPECT_EQ(mix->name(), "sceneflow+kitti15");
  EXPECT_FALSE(mix->sparse());
  auto clean = make_sceneflow(t.path("SceneFlow"), "clean");
  auto fin = make_sceneflow(t.path("SceneFlow"), "final");
  auto k15 = make_kitti(t.path("KITTI15"), 2015);
  for (std::size_t i = 0; i < 5; ++i) {
    EXPECT_EQ(mix->sample(i).left, clean->sample(i).left);
    EXPECT_EQ(mix->sample(5 + i).left, clean->sample(i).left);
    EXPECT_EQ(mix->sample(10 + i).left, fin->sample(i).left);
    EXPECT_EQ(mix->sample(15 + i).left, fin->sample(i).left);
    EXPECT_FALSE(mix->sample(i).sparse);
    EXPECT_EQ(mix->sample(i).dataset, "sceneflow");
  }
  for (std::size_t i = 20; i < 26; ++i) {
    EXPECT_EQ(mix->sample(i).left, k15->sample((i - 20) % 2).left);
    EXPECT_TRUE(mix->sample(i).sparse);
    EXPECT_EQ(mix->sample(i).dataset, "kitti15");
  }
  const std::vector<SampleFiles>& all = mix->samples();
  ASSERT_EQ(all.size(), 26u);
  for (std::size_t i = 0; i < all.size(); ++i) EXPECT_EQ(all[i].left, mix->sample(i).left);
  const StereoSample s = mix->load(25);
  EXPECT_TRUE(s.files.sparse);
  cv::Mat d = known_disp(1.0f);
  d.at<float>(0, 0) = 0.0f;
  expect_disp(s, d);
  expect_dataset_error([&] { mix->load(26); }, {"out of range"});

  // A single fold applies to all; mismatched and non-positive folds are errors.
  EXPECT_EQ(make_training_mix({"kitti15", "kitti15"}, {4}, data)->size(), 16u);
  EXPECT_TRUE(make_training_mix({"kitti15"}, {1}, data)->sparse());
  expect_dataset_error(
      [&] {
        make_training_mix({"sceneflow", "kitti15"}, {1, 2, 3}, data);
      },
      {"3 folds for 2 datasets"});
  expect_dataset_error([&] { make_training_mix({"kitti15"}, {0}, data); }, {"fold 0"});
  expect_dataset_error([&] { make_training_mix({}, {1}, data); }, {"no datasets"});
  expect_dataset_error(
      [&] {
        make_training_mix({"kitti15", "eth3d"}, {1}, data);
      },
      {"eth3d: dataset root not found: " + t.path("ETH3D")});
}

}  // namespace
}  // namespace defom::data
