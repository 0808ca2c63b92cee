// defom_demo (apps/defom_demo.cpp calls demo_main): before/after table of checkpoints on the
// synthetic TEST split and a real pair with ground truth (default: opencv-doc's Aloe at quarter
// resolution), beside OpenCV's StereoSGBM, with colourised disparity and error PNGs of the real
// pair.
#include <torch/torch.h>

#include <CLI/CLI.hpp>
#include <filesystem>
#include <iostream>

#include "data/datasets.h"
#include "data/synth.h"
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

int demo_main(int argc, char** argv) {
  App a("defom_demo",
        "defom_demo: compare checkpoints on the synthetic test split and a real stereo pair",
        "  defom_demo --config configs/quickstart.yaml --ckpt checkpoints/quickstart/initial.pth "
        "--name untrained --ckpt checkpoints/quickstart/quickstart.pth --name trained");
  CLI::App& app = a.cli();
  std::vector<std::string> ckpts, names;
  // The Aloe pair, which defom_synth holds out of its textures (the same list, so the two agree).
  const std::string doc = std::string(defom::data::kSynthTextureDir) + "/";
  const auto& aloe = defom::data::kSynthHeldOutTextures;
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
    namespace fs = std::filesystem;
    fs::create_directories(out);
    auto pair = defom::run::load_real_pair(left, right, gt, scale);
    const std::string real_name = fs::path(left).stem().string();
    auto protocol = defom::run::real_pair_protocol(real_name);
    std::shared_ptr<defom::data::StereoDataset> synth;
    if (!no_synthetic) synth = defom::data::make_eval_dataset("things", cfg.data);
    std::vector<defom::run::DemoRow> rows;
    nlohmann::json doc_json;
    const float max_disp = viz::auto_max_disparity(pair.gt, pair.gt > 0);
    cv::Mat valid = defom::eval::valid_mask(pair.gt, {}, protocol);
    for (size_t i = 0; i < ckpts.size(); ++i) {
      const std::string name = i < names.size() ? names[i] : fs::path(ckpts[i]).stem().string();
      defom::infer::PredictorOptions popts;
      popts.ckpt = ckpts[i];
      defom::infer::Predictor predictor(cfg, popts);
      defom::run::DemoRow row;
      row.name = name;
      if (synth) {
        defom::eval::EvaluateOptions eo;
        eo.log = &std::cout;
        eo.per_image_lines = false;
        std::cout << name << ": ";
        row.synthetic = defom::eval::evaluate_dataset(predictor, *synth,
                                                      defom::eval::protocol_by_name("things"), eo)
                            .accumulator.summary();
        doc_json[name]["synthetic"] = row.synthetic->to_json();
      }
      auto pred = predictor.predict(pair.left, pair.right, left);
      row.real = defom::eval::evaluate_image(pred, pair.gt, {}, protocol, {}, real_name);
      doc_json[name][real_name] = defom::eval::to_json(row.real);
      viz::write_disparity_png_color(out + "/" + real_name + "_" + name + "_disp.png", pred,
                                     max_disp);
      viz::ErrorMapOptions eopts{2.0, 0.0, false};
      viz::write_error_png(out + "/" + real_name + "_" + name + "_error.png", pred, pair.gt, valid,
                           {}, eopts);
      rows.push_back(std::move(row));
    }
    auto sgbm = defom::run::sgbm_disparity(pair, static_cast<int>(max_disp * 1.25) + 16);
    defom::run::DemoRow srow;
    srow.name = "OpenCV StereoSGBM";
    // SGBM leaves holes; they are scored as its 0 output (no invalid-pixel discount).
    srow.real = defom::eval::evaluate_image(sgbm, pair.gt, {}, protocol, {}, real_name);
    doc_json["sgbm"][real_name] = defom::eval::to_json(srow.real);
    rows.push_back(std::move(srow));
    viz::write_disparity_png_color(out + "/" + real_name + "_sgbm_disp.png", sgbm, max_disp);
    viz::write_disparity_png_color(out + "/" + real_name + "_gt_disp.png", pair.gt, max_disp,
                                   pair.gt > 0);
    defom::io::write_image_rgb(out + "/" + real_name + "_left.png", pair.left);
    const auto table =
        defom::run::demo_table(rows, real_name + " (x" + std::to_string(scale).substr(0, 4) + ")");
    doc_json["table"] = table;
    defom::util::write_file_atomic(out + "/results.json", doc_json.dump(2) + "\n");
    std::cout << "\n" << table << "\nPNGs and results.json in " << out << "/\n";
    return 0;
  });
}

}  // namespace defom::run
