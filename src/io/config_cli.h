// Command-line glue for the configuration (CLI11): every binary registers the same four options
//   --config FILE      YAML config, repeatable; layered in the order given
//   --set KEY=VALUE    override one key (value in YAML syntax), repeatable; applied after files
//   --print-config     print the fully resolved configuration and exit
//   --print-keys       print every key with its default and meaning (a markdown table) and exit
// and resolves them with resolve_config(). Torch-free.
#pragma once

#include <functional>
#include <iosfwd>
#include <string>
#include <utility>
#include <vector>

#include "io/config.h"

namespace CLI {
class App;
class Option;
}  // namespace CLI

namespace defom {

struct ConfigOptions {
  std::vector<std::string> config_files;  // --config, in command-line order
  std::vector<std::string> overrides;     // --set, in command-line order
  bool print_config = false;              // --print-config
  bool print_keys = false;                // --print-keys
  // torchrun's variables (add_distributed_options): read by resolve_config, applied after --set.
  bool torchrun_environment = false;
  // Overrides from a binary's own flags (add_iteration_options, ...), applied last; each
  // names its flag in errors.
  std::vector<ConfigOverride> flag_overrides;
};

// Registers --config/-c, --set/-s, --print-config and --print-keys on app, writing into opts (which
// must outlive app.parse()). The options go into a "Configuration" group of the help.
void add_config_options(CLI::App& app, ConfigOptions& opts);

// --iters N and --scale-iters N: the test-mode iterations, eval.valid_iters and eval.scale_iters
// of the configuration (one source for every binary), which these flags override.
void add_iteration_options(CLI::App& app, ConfigOptions& opts);

// A flag that sets one configuration key (after --set), value as typed (YAML syntax); the key's
// checks and errors are the configuration's. Returns the option for further settings (group).
CLI::Option* add_key_option(CLI::App& app, ConfigOptions& opts, const std::string& flag,
                            const std::string& key, const std::string& help);
// The same for a string value (a path): quoted, so that any text stays a string.
CLI::Option* add_key_string_option(CLI::App& app, ConfigOptions& opts, const std::string& flag,
                                   const std::string& key, const std::string& help);

// The same for a list (--dataset a --dataset b, or --dataset a,b): one override of the whole
// list, each item quoted.
CLI::Option* add_key_list_option(CLI::App& app, ConfigOptions& opts, const std::string& flag,
                                 const std::string& key, const std::string& help);

// The evaluation's flags (defom_eval, defom_sweep): --dataset (eval.datasets), --res
// (eval.middlebury_res), --root (data.datasets_root) and --on-error (eval.on_error).
void add_evaluation_options(CLI::App& app, ConfigOptions& opts);

// defom_train's distributed run: the dist section from torchrun's environment (RANK,
// WORLD_SIZE, LOCAL_RANK, LOCAL_WORLD_SIZE, MASTER_ADDR, MASTER_PORT), then from the flags
// --rank, --world-size, --local-rank, --master-addr, --master-port (in `group`).
void add_distributed_options(CLI::App& app, ConfigOptions& opts, const std::string& group);

// The dist overrides of torchrun's variables that are set; a variable that should be a number
// and is not is a ConfigError naming it.
std::vector<std::string> torchrun_environment_overrides();

// A flag of an earlier version: given, the parse fails naming the flag that replaced it.
void refuse_renamed_option(CLI::App& app, const std::string& old_flag, const std::string& new_flag,
                           const std::string& key);

// The camera section's flags (defom_infer): --calib, --rectify-alpha, --confidence, --lr-tau,
// --min-depth, --max-depth and --min-confidence set camera.<key>; in `group` of the help.
void add_camera_options(CLI::App& app, ConfigOptions& opts, const std::string& group);

// The overrides in the order they apply: --set, then the environment (torchrun_environment),
// then the binary's own flags. What resolve_config applies, and a sweep applies to each variant.
std::vector<ConfigOverride> layered_overrides(const ConfigOptions& opts);

// load_config(opts.config_files, layered_overrides(opts)): defaults -> files -> --set ->
// environment -> flags -> validate. Throws ConfigError.
Config resolve_config(const ConfigOptions& opts);

// If --print-keys or --print-config was given, writes config_keys_markdown() (--print-keys), then
// to_yaml(cfg) (--print-config) to out and returns true (the caller then exits with status 0);
// otherwise returns false and prints nothing.
bool maybe_print_config(const ConfigOptions& opts, const Config& cfg, std::ostream& out);

// The same for a run of several configurations (a sweep's variants): --print-keys prints the
// table once, --print-config each configuration after a line "# variant <name>". `variants` is
// only called when --print-config was given.
bool maybe_print_variant_configs(
    const ConfigOptions& opts,
    const std::function<std::vector<std::pair<std::string, Config>>()>& variants,
    std::ostream& out);

}  // namespace defom
