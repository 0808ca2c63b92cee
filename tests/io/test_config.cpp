// Tests of the configuration system (src/io/config*): defaults, layering, overrides, errors,
// validation and includes. Printing, the shipped files and the CLI glue: test_config_files.cpp.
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

template <class F>
std::string error_of(F&& fn) {
  return defom::testing::config_error_of(std::forward<F>(fn));
}

Config with_overrides(const std::vector<std::string>& overrides) {
  Config cfg;
  for (const auto& o : overrides) defom::apply_override(cfg, o);
  return cfg;
}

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
  EXPECT_EQ(defom::to_string(c.train.bn_mode), "train");  // the authors' runs train BatchNorm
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

  // The false | true | auto keys (YAML booleans read as their words): each word is taken and
  // printed back, another is an error naming the key and its words.
  const auto expect_tristate = [&](const std::string& key, auto word_of, const char* bad,
                                   const std::string& words) {
    for (const char* v : {"false", "true", "auto"}) {
      Config d = c;
      defom::apply_override(d, key + "=" + v);
      EXPECT_NO_THROW(defom::validate(d)) << key << "=" << v;
      EXPECT_EQ(word_of(d), v) << key;
    }
    const std::string m = error_of([&] {
      Config d = c;
      defom::apply_override(d, key + "=" + bad);
      defom::validate(d);
    });
    EXPECT_CONTAINS(m, key);
    EXPECT_CONTAINS(m, words);
  };
  expect_tristate(
      "train.channels_last",
      [](const Config& d) { return defom::to_string(d.train.channels_last); }, "yes",
      "false (NCHW), true (channels-last) or auto");
  // model.winograd is auto by default.
  EXPECT_EQ(c.model.winograd, defom::WinogradMode::automatic);
  expect_tristate(
      "model.winograd", [](const Config& d) { return defom::to_string(d.model.winograd); }, "maybe",
      "'model.winograd' must be false (direct convolutions), true");

  // The enumerated keys are read once, as the config loads: a word they do not take is an
  // error there naming the key, the words and the nearest one.
  msg = error_of([&] {
    Config d = c;
    defom::apply_override(d, "train.bn_mode=froze");
  });
  EXPECT_CONTAINS(msg, "'train.bn_mode' must be train, frozen or until_validation, got 'froze'");
  EXPECT_CONTAINS(msg, "did you mean 'frozen'?");
  for (const auto& [assignment_text, words] : std::vector<std::pair<std::string, std::string>>{
           {"model.precision=fp16", "'model.precision' must be fp32 or bf16, got 'fp16'"},
           {"eval.middlebury_res=X", "'eval.middlebury_res' must be F, H or Q"},
           {"eval.on_error=ignore", "'eval.on_error' must be stop or skip"},
           {"eval.on_error=[stop]", "'eval.on_error'"}}) {
    Config d = c;
    const std::string assignment = assignment_text;  // (a lambda cannot capture a binding)
    EXPECT_CONTAINS(error_of([&] { defom::apply_override(d, assignment); }), words);
  }
  // eval.middlebury_res takes the words of defom_eval --res too, and prints the letter.
  for (const auto& [word, res] : std::vector<std::pair<std::string, defom::MiddleburyRes>>{
           {"full", defom::MiddleburyRes::F},
           {"half", defom::MiddleburyRes::H},
           {"quarter", defom::MiddleburyRes::Q},
           {"Q", defom::MiddleburyRes::Q}}) {
    Config d = c;
    defom::apply_override(d, "eval.middlebury_res=" + word);
    EXPECT_EQ(d.eval.middlebury_res, res) << word;
    EXPECT_CONTAINS(defom::to_yaml(d), "  middlebury_res: " + defom::to_string(res) + "\n");
  }
  for (const char* v : {"stop", "skip"}) {
    Config d = c;
    defom::apply_override(d, std::string("eval.on_error=") + v);
    EXPECT_EQ(defom::to_string(d.eval.on_error), v);
  }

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
      {{"model.precision=bf16", "model.winograd=true"}, "model.winograd", "fp32 algorithm"},
      {{"train.channels_last=true", "model.winograd=true"}, "model.winograd", "NCHW tensors"},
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

// An override a binary's flag wrote names the flag (io/config_cli.h add_key_option), both when
// validation refuses its value and when the assignment itself is wrong.
TEST(ConfigValidate, NamesTheFlagThatSetAKey) {
  std::string msg = error_of([&] {
    defom::load_config({}, {{"train.batch_size=0", "--batch-size"}});
  });
  EXPECT_CONTAINS(msg, "train.batch_size = 0 (set at --batch-size (train.batch_size=0))");
  msg = error_of([&] { defom::load_config({}, {{"train.batch_sise=2", "--batch-size"}}); });
  EXPECT_CONTAINS(msg, "--batch-size (train.batch_sise=2): unknown key");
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
