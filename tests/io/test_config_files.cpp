// Tests of the configuration system: printing and saving, every shipped configs/ file, dataset
// roots and the CLI glue (src/io/config_cli.*).
#include <gtest/gtest.h>
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <atomic>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <limits>
#include <sstream>

#include "io/config.h"
#include "io/config_cli.h"
#include "io/config_test_util.h"
#include "test_util.h"

namespace fs = std::filesystem;
using defom::Config;
using defom::ConfigError;
using defom::testing::TempDir;

namespace {

std::vector<std::string> config_files_under(const fs::path& dir) {
  std::vector<std::string> files;
  for (const auto& entry : fs::directory_iterator(dir))
    if (entry.is_regular_file() && entry.path().extension() == ".yaml")
      files.push_back(entry.path().string());
  std::sort(files.begin(), files.end());
  return files;
}

const std::string kSource = DEFOM_SOURCE_DIR;
}  // namespace

// ---------------------------------------------------------------------------------------------
// Printing and saving

TEST(ConfigYaml, RoundTripGivesAnIdenticalConfig) {
  Config c;
  c.model.dinov2_encoder = "vitl";
  c.model.idepth_scale = 1.0 / 3.0;
  c.model.scale_list = {0.1, 1e-7, 12345.678, 3.0, -0.0};
  c.model.drop_path_rate = 0.0;
  c.model.scale_update = false;
  c.model.dav2_checkpoint = "path with spaces/and: colon #hash.pth";
  c.train.name = "null";
  c.train.lr = 1e-4;
  c.train.wdecay = 123456789.0;
  c.train.img_gamma = {};
  c.train.do_flip = "";
  c.train.restore_ckpt = "quote\" back\\slash\ttab\nnewline";
  c.train.train_datasets = {"sceneflow", "3dkenburns", "with,comma", "[bracket]", "~", "yes"};
  c.train.train_folds = {1, 2, 3, 4, 5, 6};
  c.train.seed = -42;
  c.train.checkpoint_dir = "ünïcode/dir";
  c.eval.datasets = {};
  c.data.roots = {{"kitti15", "/data/KITTI15"}, {"odd key: x", "'single'"}, {"empty", ""}};

  const std::string text = defom::to_yaml(c);
  Config back;
  back.train.train_datasets = {"stale"};  // replaced, not appended
  back.data.roots.clear();
  defom::apply_yaml_text(back, text, "to_yaml output");
  EXPECT_EQ(back, c) << text;
  EXPECT_EQ(defom::to_yaml(back), text);
  EXPECT_TRUE(std::signbit(back.model.scale_list[4]));

  // The defaults round trip too, and every key is printed.
  Config d;
  defom::apply_yaml_text(d, defom::to_yaml(Config{}), "defaults");
  EXPECT_EQ(d, Config{});
  const std::string defaults = defom::to_yaml(Config{});
  for (const std::string& key : defom::config_keys()) {
    const std::string leaf = key.substr(key.find('.') + 1);
    EXPECT_CONTAINS(defaults, "\n  " + leaf + ":");
  }
  EXPECT_CONTAINS(defaults, "\nmodel:\n");
  EXPECT_CONTAINS(defaults, "\ntrain:\n");
  EXPECT_CONTAINS(defaults, "\neval:\n");
  EXPECT_CONTAINS(defaults, "\ndata:\n");
  // Stable order: model before train before eval before data.
  EXPECT_LT(defaults.find("\nmodel:"), defaults.find("\ntrain:"));
  EXPECT_LT(defaults.find("\ntrain:"), defaults.find("\neval:"));
  EXPECT_LT(defaults.find("\neval:"), defaults.find("\ndata:"));
  EXPECT_CONTAINS(defaults, "  lr: 0.0002\n");
  EXPECT_CONTAINS(defaults, "  num_steps: 200000\n");
  EXPECT_CONTAINS(defaults, "  hidden_dims: [128, 128, 128]\n");
}

TEST(ConfigYaml, EqualityComparesEveryField) {
  Config a, b;
  EXPECT_EQ(a, b);
  b.data.roots["x"] = "";
  EXPECT_NE(a, b);
  b = a;
  b.model.scale_list.back() = 2.0000000001;
  EXPECT_NE(a, b);
  b = a;
  b.train.log_freq = 99;
  EXPECT_NE(a, b);
}

TEST(ConfigYaml, SaveConfigIsAtomicAndReadsBack) {
  TempDir dir;
  Config c;
  c.train.name = "saved";
  c.data.roots["eth3d"] = "/data/ETH3D";
  const fs::path target = dir.path() / "runs" / "deep" / "nested" / "config.yaml";
  defom::save_config(c, target.string());  // creates the parent directories
  ASSERT_TRUE(fs::is_regular_file(target));
  EXPECT_EQ(defom::load_config({target.string()}), c);

  // Overwrite in place; no temporary file is left next to it.
  c.train.name = "saved-again";
  defom::save_config(c, target.string());
  EXPECT_EQ(defom::load_config({target.string()}).train.name, "saved-again");
  for (const auto& entry : fs::directory_iterator(target.parent_path()))
    EXPECT_EQ(entry.path().filename(), "config.yaml") << "left behind: " << entry.path();
  std::ifstream in(target);
  std::stringstream ss;
  ss << in.rdbuf();
  EXPECT_EQ(ss.str(), defom::to_yaml(c));

  // Errors name the path.
  const std::string blocker = dir.write("file_not_dir", "x");
  const std::string bad = blocker + "/config.yaml";
  const std::string msg = defom::testing::config_error_of([&] { defom::save_config(c, bad); });
  EXPECT_CONTAINS(msg, bad);
}

// ---------------------------------------------------------------------------------------------
// The shipped config files

TEST(ConfigFiles, EveryFileLoadsValidatesAndRoundTrips) {
  std::vector<std::string> files = config_files_under(fs::path(kSource) / "configs");
  const std::vector<std::string> ablation =
      config_files_under(fs::path(kSource) / "configs" / "ablation");
  files.insert(files.end(), ablation.begin(), ablation.end());
  EXPECT_GE(files.size(), 17u);
  for (const std::string& f : files) {
    SCOPED_TRACE(f);
    Config c;
    ASSERT_NO_THROW(c = defom::load_config({f}))
        << defom::testing::config_error_of([&] { defom::load_config({f}); });
    Config back;
    defom::apply_yaml_text(back, defom::to_yaml(c), "round trip");
    EXPECT_EQ(back, c);
    // Every file says what it is in a leading comment.
    std::ifstream in(f);
    std::string first_line;
    std::getline(in, first_line);
    EXPECT_EQ(first_line.rfind("# ", 0), 0u) << first_line;
    EXPECT_EQ(c.train.folds().size(), c.train.train_datasets.size());
  }
  for (const char* name :
       {"sceneflow.yaml", "sceneflow_vitl.yaml", "kitti.yaml", "middlebury_stage1.yaml",
        "middlebury_stage2.yaml", "eth3d_stage1.yaml", "eth3d_stage2.yaml", "rvc.yaml"})
    EXPECT_TRUE(fs::is_regular_file(fs::path(kSource) / "configs" / name)) << name;
}

TEST(ConfigFiles, PaperRecipesTrainBatchNorm) {
  // Every config that reproduces a paper checkpoint trains BatchNorm (SyncBatchNorm across
  // ranks), as the authors' distributed runs did (../shared/REFERENCE.md, Training recipe).
  for (const char* name : {"sceneflow.yaml", "sceneflow_vitl.yaml", "kitti.yaml",
                           "middlebury_stage1.yaml", "middlebury_stage2.yaml", "eth3d_stage1.yaml",
                           "eth3d_stage2.yaml", "rvc_stage1.yaml", "rvc_stage2.yaml", "rvc.yaml"}) {
    const Config c = defom::load_config({kSource + "/configs/" + name});
    EXPECT_EQ(defom::to_string(c.train.bn_mode), "train") << name;
  }
}

TEST(ConfigFiles, TrainingLayoutIsNchwForParityAndAutoForTheQuickstart) {
  for (const char* name : {"sceneflow.yaml", "kitti.yaml", "finetune_custom.yaml"})
    EXPECT_EQ(
        defom::to_string(defom::load_config({kSource + "/configs/" + name}).train.channels_last),
        "false")
        << name;
  for (const char* name : {"quickstart.yaml", "quickstart_full.yaml", "sweep_synthetic.yaml"})
    EXPECT_EQ(
        defom::to_string(defom::load_config({kSource + "/configs/" + name}).train.channels_last),
        "auto")
        << name;
}

TEST(ConfigFiles, Bf16CheckFineTunesTheQuickstartModelAndChangesNothingElse) {
  // scripts/bf16_check.sh compares its runs with the quickstart's model: the same recipe but for
  // the starting weights, a short schedule at a small crop, and the logging.
  const Config q = defom::load_config({kSource + "/configs/quickstart.yaml"});
  const Config b = defom::load_config({kSource + "/configs/bf16_check.yaml"});
  EXPECT_EQ(b.train.restore_ckpt, "checkpoints/quickstart/quickstart.pth");
  EXPECT_EQ(b.train.image_size, (std::vector<int>{32, 64}));
  EXPECT_EQ(b.train.num_steps, 80);
  EXPECT_DOUBLE_EQ(b.train.lr, 2e-4);
  EXPECT_EQ(defom::to_string(b.model.precision), "fp32");  // the script sets it per run
  Config b_as_q = b;
  b_as_q.train.name = q.train.name;
  b_as_q.train.restore_ckpt = q.train.restore_ckpt;
  b_as_q.train.image_size = q.train.image_size;
  b_as_q.train.num_steps = q.train.num_steps;
  b_as_q.train.lr = q.train.lr;
  b_as_q.train.log_freq = q.train.log_freq;
  b_as_q.train.save_latest_ckpt_freq = q.train.save_latest_ckpt_freq;
  EXPECT_EQ(b_as_q, q);
}

TEST(ConfigFiles, SceneFlowIsTheReferenceRecipe) {
  const Config c = defom::load_config({kSource + "/configs/sceneflow.yaml"});
  EXPECT_EQ(c.model.dinov2_encoder, "vits");
  EXPECT_EQ(c.train.batch_size, 8);
  EXPECT_DOUBLE_EQ(c.train.lr, 2e-4);
  EXPECT_DOUBLE_EQ(c.train.wdecay, 1e-5);
  EXPECT_EQ(c.train.num_steps, 200000);
  EXPECT_EQ(c.train.image_size, (std::vector<int>{320, 736}));
  EXPECT_EQ(c.train.train_iters, 18);
  EXPECT_EQ(c.train.scale_iters, 8);
  EXPECT_EQ(c.train.train_datasets, (std::vector<std::string>{"sceneflow"}));
  EXPECT_EQ(c.train.do_flip, "v");
  EXPECT_EQ(c.eval.valid_iters, 32);
  EXPECT_EQ(c.eval.scale_iters, 8);
  EXPECT_EQ(c.eval.datasets, (std::vector<std::string>{"things"}));

  const Config l = defom::load_config({kSource + "/configs/sceneflow_vitl.yaml"});
  EXPECT_EQ(l.model.dinov2_encoder, "vitl");
  Config l_as_s = l;
  l_as_s.model.dinov2_encoder = c.model.dinov2_encoder;
  l_as_s.model.dav2_checkpoint = c.model.dav2_checkpoint;
  l_as_s.train.name = c.train.name;
  EXPECT_EQ(l_as_s, c);  // otherwise the same recipe

  const Config k = defom::load_config({kSource + "/configs/kitti.yaml"});
  EXPECT_EQ(k.model.dinov2_encoder, "vitl");
  EXPECT_EQ(k.train.train_datasets, (std::vector<std::string>{"kitti12", "kitti15", "vkitti2"}));
  EXPECT_EQ(k.train.folds(), (std::vector<int>{50, 50, 1}));
  EXPECT_EQ(k.train.num_steps, 50000);
  EXPECT_EQ(k.train.image_size, (std::vector<int>{352, 1216}));
  EXPECT_FALSE(k.train.restore_ckpt.empty());

  const Config r = defom::load_config({kSource + "/configs/rvc.yaml"});
  EXPECT_EQ(r.model.dinov2_encoder, "vits");
  EXPECT_EQ(r.train.num_steps, 20000);
  EXPECT_EQ(r.train.train_datasets.size(), 17u);
  EXPECT_EQ(r.train.train_folds.size(), 17u);
}

TEST(ConfigFiles, AblationVariantsHaveTheirSwitches) {
  struct Variant {
    const char* file;
    const char* encoder;
    bool cce, cfe, di, su;
    int scale_iters;
  };
  const std::vector<Variant> variants = {
      {"baseline.yaml", "vits", false, false, false, false, 0},
      {"cfe.yaml", "vits", false, true, false, false, 0},
      {"cce_cfe.yaml", "vits", true, true, false, false, 0},
      {"di.yaml", "vits", false, false, true, false, 0},
      {"di_su.yaml", "vits", false, false, true, true, 8},
      {"full_vits.yaml", "vits", true, true, true, true, 8},
      {"full_vitl.yaml", "vitl", true, true, true, true, 8},
  };
  const Config sceneflow = defom::load_config({kSource + "/configs/sceneflow.yaml"});
  for (const Variant& v : variants) {
    SCOPED_TRACE(v.file);
    const std::string path = kSource + "/configs/ablation/" + v.file;
    const Config c = defom::load_config({path});
    EXPECT_EQ(c.model.dinov2_encoder, v.encoder);
    EXPECT_EQ(c.model.use_defom_context, v.cce);
    EXPECT_EQ(c.model.use_defom_feature, v.cfe);
    EXPECT_EQ(c.model.depth_init, v.di);
    EXPECT_EQ(c.model.scale_update, v.su);
    EXPECT_EQ(c.train.scale_iters, v.scale_iters);
    EXPECT_EQ(c.eval.scale_iters, v.scale_iters);
    EXPECT_EQ(c.model.uses_dav2(), v.cce || v.cfe || v.di);
    // Everything else is the Scene Flow recipe it includes.
    EXPECT_EQ(c.train.num_steps, sceneflow.train.num_steps);
    EXPECT_EQ(c.train.image_size, sceneflow.train.image_size);
    EXPECT_DOUBLE_EQ(c.train.lr, sceneflow.train.lr);
    EXPECT_EQ(c.train.train_datasets, sceneflow.train.train_datasets);
    EXPECT_NE(c.train.name, sceneflow.train.name);  // their own checkpoints
    // The header comment carries the paper's parameter count.
    std::ifstream in(path);
    std::stringstream ss;
    ss << in.rdbuf();
    EXPECT_CONTAINS(ss.str(), "Trainable parameters (paper): ");
    EXPECT_CONTAINS(ss.str(), "include: ../sceneflow.yaml");
  }
}

// ---------------------------------------------------------------------------------------------
// dataset_root

TEST(ConfigData, DatasetRoot) {
  defom::DataConfig d;
  EXPECT_EQ(defom::dataset_root(d, "kitti15", "KITTI15"), "datasets/KITTI15");
  d.datasets_root = "/mnt/data";
  d.roots["kitti15"] = "/fast/kitti15";
  d.roots["eth3d"] = "";  // empty = default
  EXPECT_EQ(defom::dataset_root(d, "kitti15", "KITTI15"), "/fast/kitti15");
  EXPECT_EQ(defom::dataset_root(d, "eth3d", "ETH3D"), "/mnt/data/ETH3D");
  EXPECT_EQ(defom::dataset_root(d, "sceneflow", "SceneFlow"), "/mnt/data/SceneFlow");
  d.datasets_root = "/mnt/data/";
  EXPECT_EQ(defom::dataset_root(d, "sceneflow", "SceneFlow"), "/mnt/data/SceneFlow");
}

// ---------------------------------------------------------------------------------------------
// CLI

namespace {
void parse(CLI::App& app, std::vector<std::string> args) {
  std::vector<char*> argv;
  std::string prog = "defom_test";
  argv.push_back(prog.data());
  for (std::string& a : args) argv.push_back(a.data());
  app.parse(static_cast<int>(argv.size()), argv.data());
}
}  // namespace

TEST(ConfigCli, OptionsLayerInOrder) {
  TempDir dir;
  const std::string a = dir.write("a.yaml", "train:\n  lr: 1.0e-3\n  batch_size: 4\n");
  const std::string b = dir.write("b.yaml", "train:\n  lr: 5.0e-4\n");

  CLI::App app("test");
  defom::ConfigOptions opts;
  defom::add_config_options(app, opts);
  std::string positional;
  app.add_option("input", positional);
  parse(app, {"--config", a, "-c", b, "--set", "train.lr=1e-4", "--set",
              "model.hidden_dims=[64,64,64]", "-s", "data.roots.kitti15=/k", "input.png"});
  EXPECT_EQ(opts.config_files, (std::vector<std::string>{a, b}));
  EXPECT_EQ(opts.overrides,
            (std::vector<std::string>{"train.lr=1e-4", "model.hidden_dims=[64,64,64]",
                                      "data.roots.kitti15=/k"}));
  EXPECT_EQ(positional, "input.png");  // --set takes exactly one value
  EXPECT_FALSE(opts.print_config);

  const Config c = defom::resolve_config(opts);
  EXPECT_DOUBLE_EQ(c.train.lr, 1e-4);
  EXPECT_EQ(c.train.batch_size, 4);
  EXPECT_EQ(c.model.hidden_dims, (std::vector<int>{64, 64, 64}));
  EXPECT_EQ(c.data.roots.at("kitti15"), "/k");

  std::ostringstream out;
  EXPECT_FALSE(defom::maybe_print_config(opts, c, out));
  EXPECT_TRUE(out.str().empty());
}

TEST(ConfigCli, IterationsComeFromTheConfigAndFlagsOverrideThem) {
  // One source for the test-mode iterations of every binary: eval.valid_iters/eval.scale_iters.
  // (defom_infer --config configs/ablation/baseline.yaml used to ask for --scale-iters 0.)
  const std::string baseline = kSource + "/configs/ablation/baseline.yaml";
  {
    CLI::App app("test");
    defom::ConfigOptions opts;
    defom::add_config_options(app, opts);
    defom::add_iteration_options(app, opts);
    parse(app, {"--config", baseline});
    const Config c = defom::resolve_config(opts);
    EXPECT_EQ(c.eval.valid_iters, 32);
    EXPECT_EQ(c.eval.scale_iters, 0);
  }
  {
    CLI::App app("test");
    defom::ConfigOptions opts;
    defom::add_config_options(app, opts);
    defom::add_iteration_options(app, opts);
    // The flags win over --set, whatever the order on the command line.
    parse(app, {"--iters", "7", "--config", baseline, "--set", "eval.valid_iters=9"});
    EXPECT_EQ(defom::resolve_config(opts).eval.valid_iters, 7);
  }
  {
    CLI::App app("test");
    defom::ConfigOptions opts;
    defom::add_config_options(app, opts);
    defom::add_iteration_options(app, opts);
    // Scale updates on a model without them are the config's error, naming the key.
    parse(app, {"--config", baseline, "--scale-iters", "2"});
    const std::string msg = defom::testing::config_error_of([&] { defom::resolve_config(opts); });
    EXPECT_CONTAINS(msg, "eval.scale_iters");
  }
}

TEST(ConfigCli, PrintConfigAndErrors) {
  {
    CLI::App app("test");
    defom::ConfigOptions opts;
    defom::add_config_options(app, opts);
    parse(app, {"--print-config", "--set", "train.name=printed"});
    EXPECT_TRUE(opts.print_config);
    const Config c = defom::resolve_config(opts);
    std::ostringstream out;
    EXPECT_TRUE(defom::maybe_print_config(opts, c, out));
    EXPECT_EQ(out.str(), defom::to_yaml(c));
    EXPECT_CONTAINS(out.str(), "name: printed");
    EXPECT_CONTAINS(app.help(), "--print-config");
    EXPECT_CONTAINS(app.help(), "KEY=VALUE");
  }
  {
    CLI::App app("test");
    defom::ConfigOptions opts;
    defom::add_config_options(app, opts);
    EXPECT_THROW(parse(app, {"--set", "train.lr"}), CLI::ValidationError);
  }
  {
    CLI::App app("test");
    defom::ConfigOptions opts;
    defom::add_config_options(app, opts);
    EXPECT_THROW(parse(app, {"--config", "/nonexistent/defom.yaml"}), CLI::ValidationError);
  }
  {
    defom::ConfigOptions opts;
    opts.overrides = {"train.lr=-1"};
    EXPECT_CONTAINS(defom::testing::config_error_of([&] { defom::resolve_config(opts); }),
                    "train.lr");
  }
}
