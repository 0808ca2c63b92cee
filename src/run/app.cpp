#include "run/app.h"

#include <iostream>

#include "models/runtime.h"
#include "util/huge_pages.h"

namespace defom::run {

App::App(std::string name, const std::string& description, const std::string& examples,
         bool takes_config)
    : name_(std::move(name)), cli_(description, name_) {
  if (!examples.empty()) cli_.footer("Examples:\n" + examples);
  if (takes_config) add_config_options(cli_, config_);
}

void App::add_threads_option() {
  cli_.add_option("--threads", threads_, "intra-op threads (default: all cores)");
}

std::optional<Config> App::resolve_config() const {
  Config cfg = defom::resolve_config(config_);
  if (maybe_print_config(config_, cfg, std::cout)) return std::nullopt;
  return cfg;
}

std::string App::configure_runtime(const Config& cfg) const {
  return models::configure_runtime(threads_, cfg.model.precision);
}

int App::run(int argc, char** argv, const std::function<int()>& body) {
  // Before anything else: the heap's pages are chosen when the process starts.
  util::reexec_with_transparent_huge_pages(name_, argv);
  try {
    cli_.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return cli_.exit(e);
  }
  try {
    return body();
  } catch (const std::exception& e) {
    std::cerr << name_ << ": error: " << e.what() << "\n";
    return 1;
  }
}

}  // namespace defom::run
