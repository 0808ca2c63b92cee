// defom_demo (apps/defom_demo.cpp calls demo_main): before/after table of checkpoints on the
// synthetic TEST split and a real pair with ground truth (default: opencv-doc's Aloe at quarter
// resolution), beside OpenCV's StereoSGBM, with colourised disparity and error PNGs of the real
// pair.
#include <torch/torch.h>

#include <CLI/CLI.hpp>
#include <filesystem>
#include <iostream>

#include "data/datasets.h"
#include "synth/synth.h"
#include "eval/evaluate.h"
#include "io/config_cli.h"
#include "io/formats.h"
#include "models/runtime.h"
#include "run/app.h"
#include "run/demo.h"
#include "run/mains.h"
#include "util/atomic_file.h"
#include "viz/visualize.h"

namespace defom::run {

namespace {

namespace fs = std::filesystem;

// What every row of the comparison is scored on and written to.
struct DemoScene {
  RealPair pair;
  std::string real_name, out;
  eval::Protocol protocol;
  cv::Mat valid;                                   // the protocol's valid pixels of the real pair
  float max_disp = 0;                              // one colour range for every disparity picture
  std::shared_ptr<data::StereoDataset> synthetic;  // null with --no-synthetic
  nlohmann::json doc;
};

// One checkpoint: the synthetic split (if any) and the real pair, its pictures and JSON.
DemoRow score_checkpoint(const Config& cfg, const std::string& ckpt, const std::string& name,
                         const std::string& left_file, DemoScene& scene) {
  infer::PredictorOptions popts;
  popts.ckpt = ckpt;
  const infer::Predictor predictor(cfg, popts);
  DemoRow row;
  row.name = name;
  if (scene.synthetic) {
    eval::EvaluateOptions eo;
    eo.log = &std::cout;
    eo.per_image_lines = false;
    std::cout << name << ": ";
    row.synthetic =
        eval::evaluate_dataset(predictor, *scene.synthetic, eval::protocol_by_name("things"), eo)
            .accumulator.summary();
    scene.doc[name]["synthetic"] = row.synthetic->to_json();
  }
  const auto& pair = scene.pair;
  const auto pred = predictor.predict(pair.left, pair.right, left_file);
  row.real = eval::evaluate_image(pred, pair.gt, {}, scene.protocol, {}, scene.real_name);
  scene.doc[name][scene.real_name] = eval::to_json(row.real);
  const std::string stem = scene.out + "/" + scene.real_name + "_" + name;
  viz::write_disparity_png_color(stem + "_disp.png", pred, scene.max_disp);
  viz::write_error_png(stem + "_error.png", pred, pair.gt, scene.valid, {},
                       viz::ErrorMapOptions{2.0, 0.0, false});
  return row;
}

// OpenCV's StereoSGBM on the real pair, and the ground truth's and left image's pictures.
DemoRow score_sgbm(DemoScene& scene) {
  const auto& pair = scene.pair;
  const auto sgbm = sgbm_disparity(pair, static_cast<int>(scene.max_disp * 1.25) + 16);
  DemoRow row;
  row.name = "OpenCV StereoSGBM";
  // SGBM leaves holes; they are scored as its 0 output (no invalid-pixel discount).
  row.real = eval::evaluate_image(sgbm, pair.gt, {}, scene.protocol, {}, scene.real_name);
  scene.doc["sgbm"][scene.real_name] = eval::to_json(row.real);
  const std::string stem = scene.out + "/" + scene.real_name;
  viz::write_disparity_png_color(stem + "_sgbm_disp.png", sgbm, scene.max_disp);
  viz::write_disparity_png_color(stem + "_gt_disp.png", pair.gt, scene.max_disp, pair.gt > 0);
  io::write_image_rgb(stem + "_left.png", pair.left);
  return row;
}

}  // namespace

int demo_main(int argc, char** argv) {
  App a("defom_demo",
        "defom_demo: compare checkpoints on the synthetic test split and a real stereo pair",
        "  defom_demo --config configs/quickstart.yaml --ckpt checkpoints/quickstart/initial.pth "
        "--name untrained --ckpt checkpoints/quickstart/quickstart.pth --name trained");
  CLI::App& app = a.cli();
  std::vector<std::string> ckpts, names;
  // The Aloe pair, which defom_synth holds out of its textures (the same list, so the two agree).
  const std::string doc = std::string(defom::synth::kSynthTextureDir) + "/";
  const auto& aloe = defom::synth::kSynthHeldOutTextures;
  std::string left = doc + aloe[0], right = doc + aloe[1], gt = doc + aloe[2],
              out = "results/quickstart";
  double scale = 0.25;
  bool no_synthetic = false;
  app.add_option("--ckpt", ckpts, "checkpoint(s) to compare (repeatable)")->required();
  app.add_option("--name", names, "a name per checkpoint for the table (default: file names)");
  app.add_option("--left", left, "real pair: left image")->capture_default_str();
  app.add_option("--right", right, "real pair: right image")->capture_default_str();
  app.add_option("--gt", gt, "real pair: 8-bit ground truth (value = disparity, 0 = unknown)")
      ->capture_default_str();
  app.add_option("--scale", scale, "resize the real pair by this factor")->capture_default_str();
  app.add_option("--out", out, "folder for the PNGs and results.json")->capture_default_str();
  app.add_flag("--no-synthetic", no_synthetic,
               "skip the synthetic TEST split (eval.datasets' things)");
  a.add_threads_option();
  return a.run(argc, argv, [&]() -> int {
    const auto resolved = a.resolve_config();
    if (!resolved) return 0;
    const Config& cfg = *resolved;
    a.configure_runtime(cfg);
    fs::create_directories(out);
    DemoScene scene;
    scene.pair = load_real_pair(left, right, gt, scale);
    scene.real_name = fs::path(left).stem().string();
    scene.out = out;
    scene.protocol = real_pair_protocol(scene.real_name);
    if (!no_synthetic) scene.synthetic = data::make_eval_dataset("things", cfg.data);
    scene.max_disp = viz::auto_max_disparity(scene.pair.gt, scene.pair.gt > 0);
    scene.valid = eval::valid_mask(scene.pair.gt, {}, scene.protocol);
    std::vector<DemoRow> rows;
    for (size_t i = 0; i < ckpts.size(); ++i) {
      const std::string name = i < names.size() ? names[i] : fs::path(ckpts[i]).stem().string();
      rows.push_back(score_checkpoint(cfg, ckpts[i], name, left, scene));
    }
    rows.push_back(score_sgbm(scene));
    const std::string real_name = scene.real_name;
    auto& doc_json = scene.doc;
    const auto table =
        defom::run::demo_table(rows, real_name + " (x" + std::to_string(scale).substr(0, 4) + ")");
    doc_json["table"] = table;
    defom::util::write_file_atomic(out + "/results.json", doc_json.dump(2) + "\n");
    std::cout << "\n" << table << "\nPNGs and results.json in " << out << "/\n";
    return 0;
  });
}

}  // namespace defom::run
