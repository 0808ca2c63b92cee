// The frame every binary shares (apps/*.cpp are a line each; each tool's flags and workflow are
// one room of src/run/): the CLI11 app with the tool's description and examples, the
// configuration options, --threads, and the mapping of every exception to
// "<tool>: error: <message>" on stderr and exit status 1. Torch-free.
#pragma once

#include <CLI/CLI.hpp>
#include <functional>
#include <optional>
#include <string>
#include <vector>

#include "io/config.h"
#include "io/config_cli.h"

namespace defom::run {

class App {
 public:
  // `examples` (lines starting with two spaces) end the --help text after "Examples:" (the docs
  // tests parse them: tests/apps/test_docs_commands.cpp). A tool that takes a configuration gets
  // --config, --set, --print-config and --print-keys (io/config_cli.h).
  App(std::string name, const std::string& description, const std::string& examples,
      bool takes_config = true);

  CLI::App& cli() { return cli_; }
  const std::string& name() const { return name_; }

  // The tool's key flags (add_key_option and its kin) register into config_options().
  ConfigOptions& config_options() { return config_; }
  const ConfigOptions& config_options() const { return config_; }

  // --threads N (intra-op threads; 0 = all cores), read by configure_runtime.
  void add_threads_option();
  int threads() const { return threads_; }

  // The configuration (defaults, files, --set, environment, flags; validated). std::nullopt
  // when --print-config or --print-keys printed it instead (the tool then exits with 0).
  std::optional<Config> resolve_config() const;

  // models::configure_runtime with --threads and the config's precision.
  // Returns its summary (threads, malloc settings, CPU).
  std::string configure_runtime(const Config& cfg) const;

  // Parses argv (--help and usage errors as CLI11 prints them), then runs body: its return
  // value is the exit status; an exception is printed as "<tool>: error: <what>" and gives 1.
  int run(int argc, char** argv, const std::function<int()>& body);

 private:
  std::string name_;
  CLI::App cli_;
  ConfigOptions config_;
  int threads_ = 0;
};

}  // namespace defom::run
