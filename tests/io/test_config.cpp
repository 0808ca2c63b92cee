// Tests of the configuration system (src/io/config.*) and its CLI glue (src/io/config_cli.*).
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

namespace fs = std::filesystem;
using defom::Config;
using defom::ConfigError;

namespace {

// A unique temporary directory, removed with everything in it at scope exit.
class TempDir {
 public:
  TempDir() {
    static std::atomic<int> counter{0};
    const auto stamp = std::chrono::steady_clock::now().time_since_epoch().count();
    path_ = fs::temp_directory_path() / ("defom_test_config_" + std::to_string(::getpid()) + "_" +
                                         std::to_string(stamp) + "_" + std::to_string(counter++));
    fs::create_directories(path_);
  }
  ~TempDir() {
    std::error_code ec;
    fs::remove_all(path_, ec);
  }
  TempDir(const TempDir&) = delete;
  TempDir& operator=(const TempDir&) = delete;

  const fs::path& path() const { return path_; }
  // Writes text to path()/name (creating subdirectories) and returns the full path.
  std::string write(const std::string& name, const std::string& text) const {
    const fs::path p = path_ / name;
    fs::create_directories(p.parent_path());
    std::ofstream(p) << text;
    return p.string();
  }

 private:
  fs::path path_;
};

template <class F>
std::string error_of(F&& fn) {
  return defom::testing::config_error_of(std::forward<F>(fn));
}

Config with_overrides(const std::vector<std::string>& overrides) {
  Config cfg;
  for (const auto& o : overrides) defom::apply_override(cfg, o);
  return cfg;
}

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
// Defaults

TEST(ConfigDefaults, EqualTheReference) {
  const Config c;
  // Model arguments (REFERENCE.md, "Model arguments and their reference defaults").
  EXPECT_EQ(c.model.dinov2_encoder, "vits");
  EXPECT_DOUBLE_EQ(c.model.idepth_scale, 0.5);
  EXPECT_EQ(c.model.hidden_dims, (std::vector<int>{128, 128, 128}));
  EXPECT_EQ(c.model.corr_levels, 2);
  EXPECT_EQ(c.model.corr_radius, 4);
  EXPECT_EQ(c.model.scale_list, (std::vector<double>{0.125, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0}));
  EXPECT_EQ(c.model.scale_corr_radius, 2);
  EXPECT_EQ(c.model.n_downsample, 2);
  EXPECT_EQ(c.model.context_norm, "batch");
  EXPECT_EQ(c.model.n_gru_layers, 3);
  EXPECT_DOUBLE_EQ(c.model.drop_path_rate, 0.2);
  EXPECT_TRUE(c.model.use_defom_context && c.model.use_defom_feature && c.model.depth_init &&
              c.model.scale_update);
  EXPECT_EQ(c.train.train_iters, 18);
  EXPECT_EQ(c.train.scale_iters, 8);
  EXPECT_EQ(c.eval.valid_iters, 32);
  EXPECT_EQ(c.eval.scale_iters, 8);
  // Training recipe.
  EXPECT_DOUBLE_EQ(c.train.lr, 2e-4);
  EXPECT_DOUBLE_EQ(c.train.wdecay, 1e-5);
  EXPECT_EQ(c.train.batch_size, 8);
  EXPECT_EQ(c.train.num_steps, 200000);
  EXPECT_EQ(c.train.image_size, (std::vector<int>{320, 736}));
  EXPECT_DOUBLE_EQ(c.train.clip_grad_norm, 1.0);
  EXPECT_EQ(c.train.bn_mode, "train");  // the authors' runs train BatchNorm
  EXPECT_EQ(c.train.train_datasets, (std::vector<std::string>{"sceneflow"}));
  EXPECT_EQ(c.train.train_folds, (std::vector<int>{1}));
  EXPECT_EQ(c.train.spatial_scale, (std::vector<double>{-0.2, 0.4}));
  EXPECT_EQ(c.train.saturation_range, (std::vector<double>{0.0, 1.4}));
  EXPECT_TRUE(c.train.img_gamma.empty());
  EXPECT_EQ(c.eval.datasets, (std::vector<std::string>{"things"}));
  EXPECT_NO_THROW(defom::validate(c));
  EXPECT_NO_THROW(defom::load_config({}));
  EXPECT_EQ(defom::load_config({}), Config{});
}

TEST(ConfigDefaults, FoldsBroadcastASingleEntry) {
  Config c;
  c.train.train_datasets = {"kitti12", "kitti15", "vkitti2"};
  c.train.train_folds = {1};
  EXPECT_EQ(c.train.folds(), (std::vector<int>{1, 1, 1}));
  c.train.train_folds = {50};
  EXPECT_EQ(c.train.folds(), (std::vector<int>{50, 50, 50}));
  c.train.train_folds = {50, 50, 1};
  EXPECT_EQ(c.train.folds(), (std::vector<int>{50, 50, 1}));
  EXPECT_NO_THROW(defom::validate(c));
  c.train.train_folds = {50, 50};
  EXPECT_CONTAINS(error_of([&] { defom::validate(c); }), "train.train_folds");
}

// ---------------------------------------------------------------------------------------------
// Layering

TEST(ConfigLayering, FilesInOrderThenOverrides) {
  TempDir dir;
  const std::string a = dir.write("a.yaml",
                                  "model:\n  corr_levels: 3\ntrain:\n  lr: 1.0e-3\n"
                                  "  batch_size: 4\n  name: first\n");
  const std::string b = dir.write("b.yaml", "train:\n  lr: 5.0e-4\n  name: second\n");

  const Config only_a = defom::load_config({a});
  EXPECT_DOUBLE_EQ(only_a.train.lr, 1e-3);
  EXPECT_EQ(only_a.train.name, "first");

  const Config ab = defom::load_config({a, b});
  EXPECT_EQ(ab.model.corr_levels, 3);   // from a, untouched by b
  EXPECT_EQ(ab.train.batch_size, 4);    // from a
  EXPECT_DOUBLE_EQ(ab.train.lr, 5e-4);  // b over a
  EXPECT_EQ(ab.train.name, "second");
  EXPECT_EQ(ab.train.num_steps, 200000);  // default, untouched

  const Config ba = defom::load_config({b, a});
  EXPECT_DOUBLE_EQ(ba.train.lr, 1e-3);  // order matters
  EXPECT_EQ(ba.train.name, "first");

  const Config abo =
      defom::load_config({a, b}, {"train.lr=1e-4", "train.name=third", "train.name=fourth"});
  EXPECT_DOUBLE_EQ(abo.train.lr, 1e-4);  // override over both files
  EXPECT_EQ(abo.train.name, "fourth");   // later override wins
  EXPECT_EQ(abo.train.batch_size, 4);
}

TEST(ConfigLayering, EmptyFilesAndSectionsChangeNothing) {
  TempDir dir;
  const std::string empty = dir.write("empty.yaml", "");
  const std::string comments = dir.write("comments.yaml", "# nothing here\n");
  const std::string null_sections = dir.write("null.yaml", "model:\ntrain:\neval:\ndata:\n");
  EXPECT_EQ(defom::load_config({empty, comments, null_sections}), Config{});
}

TEST(ConfigLayering, RootsMapsMergeAcrossLayers) {
  TempDir dir;
  const std::string a =
      dir.write("a.yaml", "data:\n  datasets_root: /data\n  roots:\n    kitti15: /k15\n");
  const std::string b = dir.write("b.yaml", "data:\n  roots: {eth3d: /eth}\n");
  const Config c = defom::load_config({a, b}, {"data.roots.sceneflow=/sf"});
  EXPECT_EQ(c.data.datasets_root, "/data");
  EXPECT_EQ(c.data.roots, (std::map<std::string, std::string>{
                              {"kitti15", "/k15"}, {"eth3d", "/eth"}, {"sceneflow", "/sf"}}));
}

// ---------------------------------------------------------------------------------------------
// Overrides

TEST(ConfigOverride, AllValueKinds) {
  const Config c = with_overrides({
      "model.corr_levels=3",                          // int
      "train.seed=-7",                                // negative int
      "train.lr=1e-4",                                // double, exponent form
      "model.idepth_scale=0.25",                      // double
      "model.drop_path_rate=0",                       // an int literal for a double
      "model.scale_update=false",                     // bool
      "train.noyjitter=yes",                          // YAML 1.1 bool
      "model.dinov2_encoder=vitl",                    // string
      "train.name=my run",                            // string with a space
      "train.restore_ckpt=",                          // empty string
      "model.hidden_dims=[96, 96,96]",                // list of ints
      "model.scale_list=[0.5,1,2.0]",                 // list of doubles
      "train.train_datasets=[sceneflow,kitti]",       // list of strings
      "train.img_gamma=[]",                           // empty list
      "data.roots.kitti15=/data/kitti",               // map entry
      "data.roots.eth3d=\"/data/with space/eth3d\"",  // quoted map entry
  });
  EXPECT_EQ(c.model.corr_levels, 3);
  EXPECT_EQ(c.train.seed, -7);
  EXPECT_DOUBLE_EQ(c.train.lr, 1e-4);
  EXPECT_DOUBLE_EQ(c.model.idepth_scale, 0.25);
  EXPECT_DOUBLE_EQ(c.model.drop_path_rate, 0.0);
  EXPECT_FALSE(c.model.scale_update);
  EXPECT_TRUE(c.train.noyjitter);
  EXPECT_EQ(c.model.dinov2_encoder, "vitl");
  EXPECT_EQ(c.train.name, "my run");
  EXPECT_EQ(c.train.restore_ckpt, "");
  EXPECT_EQ(c.model.hidden_dims, (std::vector<int>{96, 96, 96}));
  EXPECT_EQ(c.model.scale_list, (std::vector<double>{0.5, 1.0, 2.0}));
  EXPECT_EQ(c.train.train_datasets, (std::vector<std::string>{"sceneflow", "kitti"}));
  EXPECT_TRUE(c.train.img_gamma.empty());
  EXPECT_EQ(c.data.roots.at("kitti15"), "/data/kitti");
  EXPECT_EQ(c.data.roots.at("eth3d"), "/data/with space/eth3d");

  const Config d = with_overrides({"model.scale_update=false", "model.scale_update=true",
                                   "train.noyjitter=on", "data.roots={a: /x, b: /y}"});
  EXPECT_TRUE(d.model.scale_update);
  EXPECT_TRUE(d.train.noyjitter);
  EXPECT_EQ(d.data.roots.size(), 2u);
  EXPECT_EQ(d.data.roots.at("b"), "/y");
}

TEST(ConfigOverride, SyntaxErrorsNameTheOverride) {
  Config c;
  std::string msg = error_of([&] { defom::apply_override(c, "train.lr"); });
  EXPECT_CONTAINS(msg, "override 'train.lr'");
  EXPECT_CONTAINS(msg, "KEY=VALUE");

  msg = error_of([&] { defom::apply_override(c, "=3"); });
  EXPECT_CONTAINS(msg, "override '=3'");

  msg = error_of([&] { defom::apply_override(c, "model.corr_levls=3"); });
  EXPECT_CONTAINS(msg, "override 'model.corr_levls=3'");
  EXPECT_CONTAINS(msg, "unknown key 'model.corr_levls'");
  EXPECT_CONTAINS(msg, "did you mean 'model.corr_levels'?");

  msg = error_of([&] { defom::apply_override(c, "modle.corr_levels=3"); });
  EXPECT_CONTAINS(msg, "override 'modle.corr_levels=3'");
  EXPECT_CONTAINS(msg, "did you mean 'model.corr_levels'?");

  msg = error_of([&] { defom::apply_override(c, "lr=1e-4"); });
  EXPECT_CONTAINS(msg, "override 'lr=1e-4'");
  EXPECT_CONTAINS(msg, "did you mean 'train.lr'?");

  // A key of an earlier version names its replacement.
  msg = error_of([&] { defom::apply_override(c, "train.freeze_bn=true"); });
  EXPECT_CONTAINS(msg, "unknown key 'train.freeze_bn'");
  EXPECT_CONTAINS(msg, "replaced by train.bn_mode");
  msg = error_of([&] {
    Config d = c;
    defom::apply_override(d, "train.bn_mode=sync");
    defom::validate(d);  // values are checked once all layers are applied
  });
  EXPECT_CONTAINS(msg, "train.bn_mode");
  EXPECT_CONTAINS(msg, "train, frozen or until_validation");

  msg = error_of([&] { defom::apply_override(c, "model.hidden_dims.0=3"); });
  EXPECT_CONTAINS(msg, "override 'model.hidden_dims.0=3'");
  EXPECT_CONTAINS(msg, "no sub-keys");

  msg = error_of([&] { defom::apply_override(c, "train.image_size=[320,"); });
  EXPECT_CONTAINS(msg, "override 'train.image_size=[320,'");
  EXPECT_CONTAINS(msg, "YAML syntax error");

  msg = error_of([&] { defom::apply_override(c, "train.batch_size=eight"); });
  EXPECT_CONTAINS(msg, "override 'train.batch_size=eight'");
  EXPECT_CONTAINS(msg, "train.batch_size");
  EXPECT_CONTAINS(msg, "integer");
  EXPECT_CONTAINS(msg, "'eight'");

  msg = error_of([&] { defom::apply_override(c, "include=base.yaml"); });
  EXPECT_CONTAINS(msg, "override 'include=base.yaml'");

  // load_config runs overrides too and keeps their names.
  msg = error_of([] { defom::load_config({}, {"train.lr=1e-4", "train.lrr=1"}); });
  EXPECT_CONTAINS(msg, "override 'train.lrr=1'");
  EXPECT_CONTAINS(msg, "did you mean 'train.lr'?");
  // A failed override leaves the earlier value alone.
  Config d;
  EXPECT_THROW(defom::apply_override(d, "train.lr=abc"), ConfigError);
  EXPECT_DOUBLE_EQ(d.train.lr, 2e-4);
}

// ---------------------------------------------------------------------------------------------
// Unknown keys and wrong types in files

TEST(ConfigErrors, UnknownKeyNamesFileLineAndNearestKey) {
  TempDir dir;
  const std::string f = dir.write("typo.yaml",
                                  "# a comment\n"
                                  "model:\n"
                                  "  corr_levls: 3\n");
  const std::string msg = error_of([&] { defom::load_config({f}); });
  EXPECT_CONTAINS(msg, f + ":3");
  EXPECT_CONTAINS(msg, "unknown key 'model.corr_levls'");
  EXPECT_CONTAINS(msg, "did you mean 'model.corr_levels'?");

  // A key in the wrong section is found in the right one.
  const std::string g = dir.write("wrong_section.yaml", "model:\n  lr: 1.0e-4\n");
  const std::string msg2 = error_of([&] { defom::load_config({g}); });
  EXPECT_CONTAINS(msg2, g + ":2");
  EXPECT_CONTAINS(msg2, "unknown key 'model.lr'");
  EXPECT_CONTAINS(msg2, "did you mean 'train.lr'?");

  // A failing document leaves the config untouched (nothing half-applied).
  Config untouched;
  EXPECT_THROW(
      defom::apply_yaml_text(untouched, "train:\n  batch_size: 2\n  bad_key: 1\n", "partial"),
      ConfigError);
  EXPECT_EQ(untouched, Config{});

  // apply_yaml_text names its origin the same way.
  Config c;
  const std::string msg3 = error_of([&] {
    defom::apply_yaml_text(c, "train:\n  batch_size: 2\n  num_step: 10\n", "inline-text");
  });
  EXPECT_CONTAINS(msg3, "inline-text:3");
  EXPECT_CONTAINS(msg3, "did you mean 'train.num_steps'?");
}

TEST(ConfigErrors, UnknownSectionAndMalformedDocuments) {
  Config c;
  std::string msg = error_of([&] { defom::apply_yaml_text(c, "modle:\n  corr_levels: 2\n", "x"); });
  EXPECT_CONTAINS(msg, "x:1");
  EXPECT_CONTAINS(msg, "unknown section 'modle'");
  EXPECT_CONTAINS(msg, "did you mean 'model'?");

  msg = error_of([&] { defom::apply_yaml_text(c, "- model\n- train\n", "x"); });
  EXPECT_CONTAINS(msg, "expected a mapping");

  msg = error_of([&] { defom::apply_yaml_text(c, "model: 3\n", "x"); });
  EXPECT_CONTAINS(msg, "section 'model' must be a mapping");

  msg = error_of([&] { defom::apply_yaml_text(c, "train:\n  lr: 1\n  lr: 2\n", "x"); });
  EXPECT_CONTAINS(msg, "x:3");
  EXPECT_CONTAINS(msg, "'train.lr' appears twice");

  msg = error_of([&] { defom::apply_yaml_text(c, "train:\n  image_size: [320, 736\n", "bad"); });
  EXPECT_CONTAINS(msg, "bad:");
  EXPECT_CONTAINS(msg, "YAML syntax error");

  msg = error_of([] { defom::load_config({"/nonexistent/defom/config.yaml"}); });
  EXPECT_CONTAINS(msg, "/nonexistent/defom/config.yaml");
}

TEST(ConfigErrors, WrongTypesNameKeyLineExpectedTypeAndValue) {
  struct Case {
    std::string yaml;
    std::string line;  // "file:line" suffix expected
    std::string key;
    std::string expected;  // words of the expected type
    std::string value;     // how the offending value is shown
  };
  const std::vector<Case> cases = {
      {"model:\n  corr_levels: abc\n", ":2", "'model.corr_levels'", "integer", "'abc'"},
      {"model:\n  corr_levels: 2.5\n", ":2", "'model.corr_levels'", "integer", "'2.5'"},
      {"model:\n  corr_levels: \"2\"\n", ":2", "'model.corr_levels'", "integer", "quoted"},
      {"model:\n  corr_levels:\n", ":2", "'model.corr_levels'", "integer", "null"},
      {"model:\n  idepth_scale: half\n", ":2", "'model.idepth_scale'", "number", "'half'"},
      {"\nmodel:\n  hidden_dims: 128\n", ":3", "'model.hidden_dims'", "list of integers", "'128'"},
      {"train:\n  image_size: [320, x]\n", ":2", "'train.image_size[1]'", "integer", "'x'"},
      {"train:\n  image_size:\n    - 320\n    - 7.5\n", ":4", "'train.image_size[1]'", "integer",
       "'7.5'"},
      {"model:\n  scale_update: maybe\n", ":2", "'model.scale_update'", "boolean", "'maybe'"},
      {"model:\n  scale_update: 1\n", ":2", "'model.scale_update'", "boolean", "'1'"},
      {"model:\n  dinov2_encoder: [vits]\n", ":2", "'model.dinov2_encoder'", "string",
       "a list [vits]"},
      {"train:\n  train_datasets: sceneflow\n", ":2", "'train.train_datasets'", "list of strings",
       "'sceneflow'"},
      {"train:\n  train_datasets: [[a]]\n", ":2", "'train.train_datasets[0]'", "string", "a list"},
      {"data:\n  roots: /data\n", ":2", "'data.roots'", "mapping", "'/data'"},
      {"data:\n  roots:\n    kitti15: [a, b]\n", ":3", "'data.roots.kitti15'", "string", "a list"},
  };
  TempDir dir;
  int i = 0;
  for (const Case& tc : cases) {
    const std::string f = dir.write("case" + std::to_string(i++) + ".yaml", tc.yaml);
    const std::string msg = error_of([&] { defom::load_config({f}); });
    SCOPED_TRACE(tc.yaml);
    EXPECT_CONTAINS(msg, f + tc.line + ":");
    EXPECT_CONTAINS(msg, "wrong type for " + tc.key);
    EXPECT_CONTAINS(msg, "expected");
    EXPECT_CONTAINS(msg, tc.expected);
    EXPECT_CONTAINS(msg, tc.value);
  }
}

// ---------------------------------------------------------------------------------------------
// Validation

TEST(ConfigValidate, OutOfRangeValuesNameTheKey) {
  struct Case {
    std::vector<std::string> overrides;
    std::string key;
    std::string words;  // part of the explanation
  };
  const std::vector<Case> cases = {
      {{"model.dinov2_encoder=vitx"}, "model.dinov2_encoder", "vits, vitb, vitl, vitg"},
      {{"model.context_norm=layer"}, "model.context_norm", "batch, group, instance, none"},
      {{"model.corr_levels=0"}, "model.corr_levels", "between 1 and 4"},
      {{"model.corr_levels=5"}, "model.corr_levels", "between 1 and 4"},
      {{"model.corr_radius=0"}, "model.corr_radius", ">= 1"},
      {{"model.scale_corr_radius=-1"}, "model.scale_corr_radius", ">= 0"},
      {{"model.scale_list=[]"}, "model.scale_list", "empty"},
      {{"model.scale_list=[0.5, 0]"}, "model.scale_list", "> 0"},
      {{"model.n_downsample=1"}, "model.n_downsample", "reference supports 2"},
      {{"model.n_downsample=4"}, "model.n_downsample", "reference supports 2"},
      {{"model.n_gru_layers=4"}, "model.n_gru_layers", "between 1 and 3"},
      {{"model.hidden_dims=[128,128]"}, "model.hidden_dims", "exactly 3"},
      {{"model.hidden_dims=[128,0,128]"}, "model.hidden_dims", "> 0"},
      {{"model.idepth_scale=0"}, "model.idepth_scale", "> 0"},
      {{"model.drop_path_rate=1.0"}, "model.drop_path_rate", "[0, 1)"},
      {{"model.precision=fp16"}, "model.precision", "fp32 or bf16"},
      {{"train.lr=0"}, "train.lr", "> 0"},
      {{"train.lr=.nan"}, "train.lr", "finite"},
      {{"train.wdecay=-.inf"}, "train.wdecay", "finite"},
      {{"model.scale_list=[1.0, .inf]"}, "model.scale_list", "finite"},
      {{"train.wdecay=-1e-5"}, "train.wdecay", ">= 0"},
      {{"train.batch_size=0"}, "train.batch_size", ">= 1"},
      {{"train.num_steps=0"}, "train.num_steps", ">= 1"},
      {{"train.image_size=[320]"}, "train.image_size", "two values"},
      {{"train.image_size=[320, 730]"}, "train.image_size", "multiples of 32"},
      {{"train.image_size=[-320, 736]"}, "train.image_size", "positive"},
      {{"train.train_iters=0"}, "train.train_iters", ">= 1"},
      {{"train.scale_iters=19"}, "train.scale_iters", "between 0 and train.train_iters"},
      {{"train.scale_iters=-1"}, "train.scale_iters", "between 0 and train.train_iters"},
      {{"eval.valid_iters=0"}, "eval.valid_iters", ">= 1"},
      {{"eval.scale_iters=33"}, "eval.scale_iters", "between 0 and eval.valid_iters"},
      {{"train.train_datasets=[sceneflow, kitti12]", "train.train_folds=[1, 2, 3]"},
       "train.train_folds",
       "one entry per dataset"},
      {{"train.train_folds=[0]"}, "train.train_folds", ">= 1"},
      {{"train.train_datasets=[]"}, "train.train_datasets", "at least one"},
      {{"train.train_datasets=[sceneflw]"}, "train.train_datasets", "did you mean 'sceneflow'?"},
      {{"eval.datasets=[kitti2015]"}, "eval.datasets", "unknown dataset 'kitti2015'"},
      {{"model.precision=fp32", "train.do_flip=x"}, "train.do_flip", "h or v"},
      {{"train.spatial_scale=[0.4, -0.2]"}, "train.spatial_scale", "must not exceed"},
      {{"train.spatial_scale=[0.4]"}, "train.spatial_scale", "two values"},
      {{"train.saturation_range=[0, 1, 2]"}, "train.saturation_range", "two values"},
      {{"train.img_gamma=[1.2]"}, "train.img_gamma", "two values"},
      {{"train.img_gamma=[0, 1.2]"}, "train.img_gamma", "> 0"},
      {{"train.clip_grad_norm=0"}, "train.clip_grad_norm", "> 0"},
      {{"train.num_workers=-1"}, "train.num_workers", ">= 0"},
      {{"train.device=gpu"}, "train.device", "cpu, cuda"},
      {{"train.device=cuda:x"}, "train.device", "cpu, cuda"},
      {{"train.val_freq=0"}, "train.val_freq", ">= 1"},
      {{"train.save_latest_ckpt_freq=0"}, "train.save_latest_ckpt_freq", ">= 1"},
      {{"train.save_ckpt_freq=0"}, "train.save_ckpt_freq", ">= 1"},
      {{"train.log_freq=0"}, "train.log_freq", ">= 1"},
      {{"train.name="}, "train.name", "empty"},
      {{"eval.middlebury_res=X"}, "eval.middlebury_res", "F, H or Q"},
      {{"data.datasets_root="}, "data.datasets_root", "empty"},
      {{"model.scale_update=false"},
       "model.scale_update",
       "set train.scale_iters and eval.scale_iters to 0"},
      {{"model.scale_update=false", "train.scale_iters=0"},
       "model.scale_update",
       "eval.scale_iters = 8"},
  };
  for (const Case& tc : cases) {
    SCOPED_TRACE(tc.overrides.back());
    const Config c = with_overrides(tc.overrides);
    const std::string msg = error_of([&] { defom::validate(c); });
    EXPECT_CONTAINS(msg, tc.key + " = ");
    EXPECT_CONTAINS(msg, tc.words);
  }

  // Values at the edges of the ranges pass.
  const Config ok =
      with_overrides({"model.corr_levels=4", "model.corr_levels=1", "model.n_downsample=3",
                      "model.n_gru_layers=1", "model.scale_corr_radius=0", "train.scale_iters=18",
                      "eval.scale_iters=0", "train.device=cuda:1", "train.do_flip=h",
                      "train.img_gamma=[0.8, 1.2]", "train.num_workers=0", "model.precision=bf16",
                      "eval.datasets=[]", "train.image_size=[32, 64]", "train.wdecay=0"});
  EXPECT_NO_THROW(defom::validate(ok));
  EXPECT_NO_THROW(defom::validate(
      with_overrides({"model.scale_update=false", "train.scale_iters=0", "eval.scale_iters=0"})));
}

TEST(ConfigValidate, ReportsEveryProblemAndWhereItWasSet) {
  TempDir dir;
  const std::string f = dir.write("bad.yaml", "model:\n  corr_levels: 9\ntrain:\n  lr: -1.0\n");
  const std::string msg = error_of([&] { defom::load_config({f}, {"train.batch_size=0"}); });
  EXPECT_CONTAINS(msg, "3 problems");
  EXPECT_CONTAINS(msg, "model.corr_levels = 9 (set at " + f + ":2)");
  EXPECT_CONTAINS(msg, "train.lr = -1.0 (set at " + f + ":4)");
  EXPECT_CONTAINS(msg, "train.batch_size = 0 (set at override 'train.batch_size=0')");
}

// ---------------------------------------------------------------------------------------------
// Includes

TEST(ConfigInclude, AppliesIncludedFilesFirstRelativeToTheIncluder) {
  TempDir dir;
  dir.write("base.yaml", "train:\n  lr: 1.0e-3\n  batch_size: 4\nmodel:\n  corr_levels: 3\n");
  dir.write("more/extra.yaml", "eval:\n  valid_iters: 16\n");
  // The include is resolved relative to the including file, not the working directory; the
  // including file's own keys win whatever their position relative to `include:`.
  const std::string child = dir.write("variants/child.yaml",
                                      "train:\n  lr: 5.0e-4\n"
                                      "include: [../base.yaml, ../more/extra.yaml]\n");
  const Config c = defom::load_config({child});
  EXPECT_DOUBLE_EQ(c.train.lr, 5e-4);
  EXPECT_EQ(c.train.batch_size, 4);
  EXPECT_EQ(c.model.corr_levels, 3);
  EXPECT_EQ(c.eval.valid_iters, 16);

  // Single-file form, nested includes, and an override on top.
  const std::string grandchild =
      dir.write("variants/deeper/gc.yaml", "include: ../child.yaml\nmodel:\n  corr_levels: 4\n");
  const Config g = defom::load_config({grandchild}, {"train.batch_size=2"});
  EXPECT_EQ(g.model.corr_levels, 4);
  EXPECT_DOUBLE_EQ(g.train.lr, 5e-4);
  EXPECT_EQ(g.train.batch_size, 2);
  EXPECT_EQ(g.eval.valid_iters, 16);

  // apply_yaml_text with a file origin resolves includes next to that file.
  Config t;
  defom::apply_yaml_text(t, "include: ../base.yaml\n", (dir.path() / "variants/x.yaml").string());
  EXPECT_EQ(t.train.batch_size, 4);

  // The same file included twice (a diamond) is not a cycle.
  dir.write("d1.yaml", "include: base.yaml\n");
  dir.write("d2.yaml", "include: base.yaml\n");
  const std::string diamond = dir.write("diamond.yaml", "include: [d1.yaml, d2.yaml]\n");
  EXPECT_EQ(defom::load_config({diamond}).train.batch_size, 4);
}

TEST(ConfigInclude, DetectsCyclesAndMissingFiles) {
  TempDir dir;
  const std::string a = dir.write("a.yaml", "include: b.yaml\n");
  dir.write("b.yaml", "train:\n  lr: 1.0e-3\ninclude: sub/c.yaml\n");
  dir.write("sub/c.yaml", "include: ../a.yaml\n");
  std::string msg = error_of([&] { defom::load_config({a}); });
  EXPECT_CONTAINS(msg, "include cycle");
  EXPECT_CONTAINS(msg, "a.yaml -> ");
  EXPECT_CONTAINS(msg, "b.yaml -> ");
  EXPECT_CONTAINS(msg, "c.yaml -> ");

  const std::string self = dir.write("self.yaml", "include: self.yaml\n");
  msg = error_of([&] { defom::load_config({self}); });
  EXPECT_CONTAINS(msg, "include cycle");

  const std::string missing = dir.write("missing.yaml", "# x\ninclude: nothere.yaml\n");
  msg = error_of([&] { defom::load_config({missing}); });
  EXPECT_CONTAINS(msg, missing + ":2");
  EXPECT_CONTAINS(msg, "nothere.yaml");

  const std::string bad = dir.write("bad_include.yaml", "include: {a: b}\n");
  msg = error_of([&] { defom::load_config({bad}); });
  EXPECT_CONTAINS(msg, "'include' expects a file name");

  // An error inside an included file names that file and line.
  dir.write("inner.yaml", "train:\n  batch_size: x\n");
  const std::string outer = dir.write("outer.yaml", "include: inner.yaml\n");
  msg = error_of([&] { defom::load_config({outer}); });
  EXPECT_CONTAINS(msg, (dir.path() / "inner.yaml").string() + ":2");
}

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
  const std::string msg = error_of([&] { defom::save_config(c, bad); });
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
    ASSERT_NO_THROW(c = defom::load_config({f})) << error_of([&] { defom::load_config({f}); });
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
    EXPECT_EQ(c.train.bn_mode, "train") << name;
  }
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
    const std::string msg = error_of([&] { defom::resolve_config(opts); });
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
    EXPECT_CONTAINS(error_of([&] { defom::resolve_config(opts); }), "train.lr");
  }
}
