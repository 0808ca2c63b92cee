// defom_infer (apps/defom_infer.cpp calls infer_main): disparity for any rectified stereo pair (or
// folders / globs of pairs).
#include <torch/torch.h>

#include <CLI/CLI.hpp>
#include <iostream>

#include "run/infer.h"
#include "io/config_cli.h"
#include "models/runtime.h"
#include "run/app.h"
#include "run/mains.h"

namespace defom::run {

int infer_main(int argc, char** argv) {
  App a(
      "defom_infer",
      "defom_infer: DEFOM-Stereo disparity for stereo pairs.\n"
      "Writes a PFM disparity (pixels, left view) and a colourised PNG per pair. With --calib, "
      "raw\n"
      "pairs are rectified first and --depth / --cloud give metric depth and point clouds (in the\n"
      "rectified left camera frame); --confidence adds a left-right consistency check.",
      "  defom_infer --ckpt checkpoints/defomstereo_vits_sceneflow.pth --left L.png --right R.png "
      "--out disp.pfm\n"
      "  defom_infer --ckpt checkpoints/defomstereo_vits_sceneflow.pth --calib stereo.yml --left "
      "L.png --right R.png --out disp.pfm --depth depth.pfm --cloud cloud.ply");
  CLI::App& app = a.cli();
  ConfigOptions& config_opts = a.config_options();
  std::string left, right;
  defom::infer::PredictorOptions popts;
  defom::run::InferOptions iopts;
  iopts.out = "results/infer";
  bool no_png = false;
  app.add_option("--left", left, "left image, folder of left images, or glob (quote it)");
  app.add_option("--right", right,
                 "right image, folder, or glob, paired with --left in sorted order");
  app.add_option("--ckpt", popts.ckpt,
                 "DEFOM-Stereo checkpoint (.pth: the authors' or defom_train's)");
  app.add_flag(
      "--fill-deterministic", popts.fill_deterministic,
      "use the deterministic weight fill of ../shared/golden/FILL.md instead of a checkpoint "
      "(parity checks against the reference)");
  app.add_flag("!--no-strict", popts.strict, "allow missing/unexpected checkpoint keys (reported)");
  defom::add_iteration_options(app, config_opts);
  app.add_option("--out", iopts.out, "output .pfm for one pair, else an output folder")
      ->capture_default_str();
  app.add_flag("--no-png", no_png, "do not write the colourised PNG");
  app.add_option("--max-disp", iopts.max_disp,
                 "colour range of the PNG (default: 99th percentile per image)");
  app.add_option("--scale", iopts.scale,
                 "resize both images by this factor first (e.g. 0.25 for quarter resolution)")
      ->check(CLI::Range(0.01, 4.0));
  a.add_threads_option();
  const std::string geo = "calibrated geometry (the camera: section of a config)";
  defom::add_camera_options(app, config_opts, geo);
  app.add_option("--save-rectified", iopts.save_rectified,
                 "folder: the rectified pair and rectified.json (fx fy cx0 cx1 cy, baseline)")
      ->group(geo);
  app.add_flag("--raw-frame", iopts.raw_frame,
               "also write each depth mapped back onto the raw left image (<name>_raw)")
      ->group(geo);
  app.add_option("--depth", iopts.depth,
                 "depth output (repeatable): X.pfm (float metres, inf = invalid) or X.png (16-bit "
                 "millimetres, 0 = invalid); each also writes X_color.png with a legend")
      ->group(geo);
  app.add_option("--cloud", iopts.cloud, "point cloud X.ply (binary, x y z metres + colour)")
      ->group(geo);
  app.add_option("--cloud-preview", iopts.cloud_preview, "top-down view of the point cloud, X.png")
      ->group(geo);
  return a.run(argc, argv, [&]() -> int {
    const auto resolved = a.resolve_config();
    if (!resolved) return 0;
    const Config& cfg = *resolved;
    if (left.empty() || right.empty())
      throw std::invalid_argument("--left and --right are required");
    a.configure_runtime(cfg);
    iopts.write_png = !no_png;
    iopts.camera = cfg.camera;
    auto pairs = defom::run::expand_pairs(left, right);
    defom::infer::Predictor predictor(cfg, popts);
    std::cerr << "defom_infer: " << cfg.model.dinov2_encoder << " model, "
              << predictor.model()->count_parameters(true) / 1e6 << "M trainable parameters, "
              << pairs.size() << " pair(s), " << predictor.iters() << " iterations ("
              << predictor.scale_iters() << " scale updates)\n";
    defom::run::run_inference(predictor, pairs, iopts, std::cerr);
    return 0;
  });
}

}  // namespace defom::run
