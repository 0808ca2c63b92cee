#include "io/config_cli.h"

#include <CLI/CLI.hpp>
#include <cstdlib>
#include <ostream>

namespace defom {

void add_config_options(CLI::App& app, ConfigOptions& opts) {
  const std::string group = "Configuration";
  // The validators' own descriptions would repeat the type names in the help ("FILE:FILE").
  CLI::Validator existing_file = CLI::ExistingFile;
  existing_file.description("");
  app.add_option(
         "-c,--config", opts.config_files,
         "YAML configuration file (sections model, train, eval, data, camera). Repeatable: the "
         "files are layered in the order given over the built-in defaults, each one "
         "overriding the keys it sets (e.g. --config configs/sceneflow.yaml --config "
         "my_paths.yaml). A file may start with 'include: base.yaml'.")
      ->type_name("FILE")
      ->check(existing_file)
      ->allow_extra_args(false)
      ->group(group);
  app.add_option("-s,--set", opts.overrides,
                 "Override one key after all --config files, as section.key=value with the value "
                 "in YAML syntax. Repeatable, applied in order. Examples: --set train.lr=1e-4 "
                 "--set model.hidden_dims=[128,128,128] --set train.train_datasets=[sceneflow] "
                 "--set data.roots.kitti15=/data/KITTI15 --set model.scale_update=false")
      ->type_name("KEY=VALUE")
      ->allow_extra_args(false)
      ->check(CLI::Validator(
          [](std::string& s) -> std::string {
            if (s.find('=') == std::string::npos)
              return "expected KEY=VALUE (e.g. train.lr=1e-4), got '" + s + "'";
            return std::string();
          },
          ""))
      ->group(group);
  app.add_flag("--print-config", opts.print_config,
               "Print the fully resolved configuration (defaults + files + --set) as YAML and "
               "exit; the output is itself a valid --config file.")
      ->group(group);
  app.add_flag("--print-keys", opts.print_keys,
               "Print every configuration key with its default and meaning (a markdown table) "
               "and exit.")
      ->group(group);
}

namespace {

// A YAML double-quoted scalar holding `v` exactly.
std::string yaml_quoted(const std::string& v) {
  std::string quoted = "\"";
  for (const char ch : v) {
    if (ch == '"' || ch == '\\') quoted += '\\';
    quoted += ch;
  }
  return quoted + "\"";
}

// Records `assignment` as a flag override, after reading it once into a scratch config so
// that a value the key cannot take fails the parse naming the flag (a range or consistency
// problem is the config's validation's, once every layer is applied).
void push_flag_override(ConfigOptions& opts, const std::string& flag,
                        const std::string& assignment) {
  try {
    Config scratch;
    apply_override(scratch, assignment);
  } catch (const ConfigError& e) {
    throw CLI::ValidationError(flag, e.what());
  }
  opts.flag_overrides.push_back({assignment, flag});
}

CLI::Option* add_override(CLI::App& app, ConfigOptions& opts, const std::string& flag,
                          const std::string& key, const std::string& help, bool quote) {
  return app.add_option_function<std::string>(
      flag,
      [&opts, flag, key, quote](const std::string& v) {
        push_flag_override(opts, flag, key + "=" + (quote ? yaml_quoted(v) : v));
      },
      help + " (" + key + ")");
}

}  // namespace

CLI::Option* add_key_option(CLI::App& app, ConfigOptions& opts, const std::string& flag,
                            const std::string& key, const std::string& help) {
  return add_override(app, opts, flag, key, help, /*quote=*/false)->type_name("X");
}

CLI::Option* add_key_string_option(CLI::App& app, ConfigOptions& opts, const std::string& flag,
                                   const std::string& key, const std::string& help) {
  return add_override(app, opts, flag, key, help, /*quote=*/true)->type_name("FILE");
}

CLI::Option* add_key_list_option(CLI::App& app, ConfigOptions& opts, const std::string& flag,
                                 const std::string& key, const std::string& help) {
  return app
      .add_option_function<std::vector<std::string>>(
          flag,
          [&opts, flag, key](const std::vector<std::string>& values) {
            std::string list;
            for (const auto& v : values) list += (list.empty() ? "" : ", ") + yaml_quoted(v);
            push_flag_override(opts, flag, key + "=[" + list + "]");
          },
          help + " (" + key + ")")
      ->delimiter(',')
      ->type_name("NAME");
}

void add_iteration_options(CLI::App& app, ConfigOptions& opts) {
  add_key_option(app, opts, "--iters", "eval.valid_iters", "update iterations in test mode")
      ->type_name("N");
  add_key_option(app, opts, "--scale-iters", "eval.scale_iters",
                 "of which the first N are scale updates")
      ->type_name("N");
}

void add_evaluation_options(CLI::App& app, ConfigOptions& opts) {
  std::string names;
  for (const std::string& n : known_eval_datasets()) names += n + " | ";
  add_key_list_option(
      app, opts, "--dataset", "eval.datasets",
      "evaluation sets: " + names + "custom:<name> of data.custom (repeatable or comma-separated)");
  add_key_option(app, opts, "--res", "eval.middlebury_res",
                 "resolution of middlebury: full | half | quarter (or F, H, Q)")
      ->type_name("RES");
  add_key_string_option(app, opts, "--root", "data.datasets_root",
                        "folder holding the datasets under the reference's folder names")
      ->type_name("DIR");
  add_key_option(app, opts, "--on-error", "eval.on_error",
                 "a sample that cannot be read or evaluated: stop | skip")
      ->type_name("stop|skip");
}

std::vector<std::string> torchrun_environment_overrides() {
  std::vector<std::string> overrides;
  const struct {
    const char* env;
    const char* key;
    bool number;
  } variables[] = {{"WORLD_SIZE", "dist.world_size", true},
                   {"RANK", "dist.rank", true},
                   {"LOCAL_RANK", "dist.local_rank", true},
                   {"LOCAL_WORLD_SIZE", "dist.local_world_size", true},
                   {"MASTER_ADDR", "dist.master_addr", false},
                   {"MASTER_PORT", "dist.master_port", true}};
  for (const auto& v : variables) {
    const char* value = std::getenv(v.env);
    if (!value || !*value) continue;
    const std::string text = value;
    if (v.number && text.find_first_not_of("0123456789") != std::string::npos)
      throw ConfigError(std::string("environment variable ") + v.env + "='" + text +
                        "': expected a non-negative integer (" + v.key + ")");
    overrides.push_back(std::string(v.key) + "=" + (v.number ? text : yaml_quoted(text)));
  }
  return overrides;
}

void add_distributed_options(CLI::App& app, ConfigOptions& opts, const std::string& group) {
  opts.torchrun_environment = true;
  const struct {
    const char* flag;
    const char* key;
    const char* help;
  } flags[] = {
      {"--world-size", "dist.world_size", "number of processes (env WORLD_SIZE; 1 = one process)"},
      {"--rank", "dist.rank", "global rank of this process (env RANK)"},
      {"--local-rank", "dist.local_rank", "rank on this machine (env LOCAL_RANK)"},
      {"--master-port", "dist.master_port", "free TCP port on rank 0's machine (env MASTER_PORT)"},
  };
  for (const auto& f : flags) add_key_option(app, opts, f.flag, f.key, f.help)->group(group);
  add_key_string_option(app, opts, "--master-addr", "dist.master_addr",
                        "address of rank 0's machine (env MASTER_ADDR)")
      ->type_name("ADDR")
      ->group(group);
}

void refuse_renamed_option(CLI::App& app, const std::string& old_flag, const std::string& new_flag,
                           const std::string& key) {
  app.add_option_function<std::string>(
         old_flag,
         [old_flag, new_flag, key](const std::string&) {
           throw CLI::ValidationError(
               old_flag, "was renamed " + new_flag + " (" + key + "): use " + new_flag + " N");
         },
         "")
      ->group("");  // hidden from the help
}

void add_camera_options(CLI::App& app, ConfigOptions& opts, const std::string& group) {
  add_key_string_option(app, opts, "--calib", "camera.calib",
                        "stereo calibration: OpenCV FileStorage YAML/XML (K1 D1 K2 D2 R T [R1 R2 "
                        "P1 P2]; several files comma-separated are merged), two ROS camera_info "
                        "files 'left.yaml,right.yaml', KITTI calib_cam_to_cam.txt, "
                        "Middlebury/ETH3D calib.txt")
      ->group(group);
  const struct {
    const char* flag;
    const char* key;
    const char* help;
  } numbers[] = {
      {"--rectify-alpha", "camera.rectify_alpha",
       "stereoRectify's alpha: 0 = only valid pixels, 1 = all raw pixels kept (default 0)"},
      {"--lr-tau", "camera.lr_tau", "left-right consistency threshold in pixels (default 1)"},
      {"--min-depth", "camera.min_depth", "cloud: drop points nearer than this (m)"},
      {"--max-depth", "camera.max_depth", "cloud: drop points farther than this (m)"},
      {"--min-confidence", "camera.min_confidence",
       "cloud: drop points whose left-right confidence is below, in [0, 1] (needs "
       "--confidence)"},
  };
  for (const auto& n : numbers) add_key_option(app, opts, n.flag, n.key, n.help)->group(group);
  app.add_flag_callback(
         "--confidence", [&opts] { opts.flag_overrides.push_back({"camera.confidence=true", "--confidence"}); },
         "left-right consistency: a second forward on the mirrored, swapped pair (doubles the "
         "time); writes <disp>_conf.pfm/.png (exp(-|dL - dR|)) and <disp>_occ.png "
         "(camera.confidence)")
      ->group(group);
}

std::vector<ConfigOverride> layered_overrides(const ConfigOptions& opts) {
  std::vector<ConfigOverride> overrides(opts.overrides.begin(), opts.overrides.end());
  if (opts.torchrun_environment) {
    for (const auto& o : torchrun_environment_overrides())
      overrides.push_back({o, "the torchrun environment"});
  }
  overrides.insert(overrides.end(), opts.flag_overrides.begin(), opts.flag_overrides.end());
  return overrides;
}

Config resolve_config(const ConfigOptions& opts) {
  return load_config(opts.config_files, layered_overrides(opts));
}

bool maybe_print_variant_configs(
    const ConfigOptions& opts,
    const std::function<std::vector<std::pair<std::string, Config>>()>& variants,
    std::ostream& out) {
  if (!opts.print_keys && !opts.print_config) return false;
  if (opts.print_keys) out << config_keys_markdown();
  if (opts.print_config)
    for (const auto& [name, cfg] : variants())
      out << "# variant " << name << "\n" << to_yaml(cfg) << "\n";
  out.flush();
  return true;
}

bool maybe_print_config(const ConfigOptions& opts, const Config& cfg, std::ostream& out) {
  if (!opts.print_keys && !opts.print_config) return false;
  if (opts.print_keys) out << config_keys_markdown();
  if (opts.print_config) out << to_yaml(cfg);
  out.flush();
  return true;
}

}  // namespace defom
