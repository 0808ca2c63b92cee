// Bad dataset input at evaluation time: a truncated ground-truth PNG and a vanished image are
// reported by file and skipped (eval.on_error skip, `defom_eval --on-error skip`) or stop the
// run with the file's name (the default).
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <sstream>

#include "data/datasets.h"
#include "data/datasets_test_util.h"
#include "eval/evaluate.h"
#include "eval/metrics.h"
#include "infer/predictor_test_util.h"

namespace {

using defom::data::testing::TempTree;
using namespace defom::eval;
namespace infer = defom::infer;

class EvalOnError : public ::testing::Test {
 protected:
  void SetUp() override {
    for (int i = 0; i < 4; ++i) {
      const std::string frame = "00000" + std::to_string(i) + "_10";
      tree_.image("KITTI15/training/image_2/" + frame + ".png", i, 96, 64);
      tree_.image("KITTI15/training/image_3/" + frame + ".png", i + 1, 96, 64);
      tree_.png16("KITTI15/training/disp_occ_0/" + frame + ".png", cv::Mat(64, 96, CV_32FC1, 7.0f),
                  256.0);
    }
    // Sample 1: its ground truth cut to half its bytes; sample 2: its right image vanished.
    const std::string gt = tree_.path("KITTI15/training/disp_occ_0/000001_10.png");
    std::filesystem::resize_file(gt, std::filesystem::file_size(gt) / 2);
    data_.datasets_root = tree_.root();
    dataset_ = defom::data::make_eval_dataset("kitti15", data_);
    tree_.remove("KITTI15/training/image_3/000002_10.png");
    predictor_ = defom::testing::tiny_baseline_predictor();
  }

  TempTree tree_;
  defom::DataConfig data_;
  std::unique_ptr<defom::data::StereoDataset> dataset_;
  std::unique_ptr<infer::Predictor> predictor_;
};

TEST_F(EvalOnError, SkipReportsEachBadFileAndEvaluatesTheRest) {
  ASSERT_EQ(dataset_->size(), 4u);
  std::ostringstream log;
  EvaluateOptions o;
  o.log = &log;
  o.on_error = defom::OnError::skip;
  const auto r = evaluate_dataset(*predictor_, *dataset_, kitti_protocol("2015"), o);
  EXPECT_EQ(r.errors, 2);
  const std::string text = log.str();
  EXPECT_NE(text.find("disp_occ_0/000001_10.png"), std::string::npos) << text;
  EXPECT_NE(text.find("image_3/000002_10.png"), std::string::npos) << text;
  EXPECT_EQ(r.accumulator.images().size(), 2u) << text;  // samples 0 and 3
}

TEST_F(EvalOnError, StopNamesTheFirstBadFile) {
  EvaluateOptions o;
  o.on_error = defom::OnError::stop;
  try {
    evaluate_dataset(*predictor_, *dataset_, kitti_protocol("2015"), o);
    FAIL() << "a truncated ground truth must stop the evaluation";
  } catch (const std::exception& e) {
    EXPECT_NE(std::string(e.what()).find("disp_occ_0/000001_10.png"), std::string::npos)
        << e.what();
  }
}

}  // namespace
