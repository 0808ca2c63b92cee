// Fuzzes the layered YAML configuration (io/config.h) the way the binaries use it:
// load_config({file}, overrides) with the input's YAML as the file and `--set` values.
// Input layout: YAML text, then '\0'-separated `key=value` overrides (at most 16).
// Invariants: only ConfigError escapes; a configuration that loads prints (to_yaml) to YAML
// that loads back to the same configuration and validates.
#include <string>
#include <vector>

#include "fuzz_util.h"
#include "io/config.h"

namespace {

const char kBase[] =
    "train:\n  batch_size: 2\n  image_size: [64, 96]\ndata:\n  roots:\n    kitti15: /k\n";

void write_seeds(const std::string& dir) {
  using defom::fuzz::put_file;
  put_file(dir + "/defaults.yaml", defom::to_yaml(defom::Config{}));
  put_file(dir + "/small.yaml", std::string("model:\n  dinov2_encoder: vitb\n  hidden_dims: "
                                            "[64, 64, 64]\ntrain:\n  lr: 1.0e-4\n  num_steps: 10\n"
                                            "  do_flip: h\n  img_gamma: [0.8, 1.2]\n") +
                                    '\0' + "train.seed=7" + '\0' + "eval.datasets=[kitti15,eth3d]");
  put_file(dir + "/include.yaml", std::string("include: base.yaml\ntrain:\n  name: \"a b: c\"\n") +
                                      '\0' + "data.roots.sceneflow=/data/sf" + '\0' +
                                      "model.use_defom_context=false");
  put_file(dir + "/overrides_only.yaml", std::string("{}\n") + '\0' + "train.train_datasets=[" +
                                             "sceneflow, kitti]" + '\0' +
                                             "train.train_folds=[1, 5]");
  // Regression: a data.roots key longer than YAML's 1024-character limit for implicit keys.
  put_file(dir + "/long_root_key.yaml",
           std::string("{}\n") + '\0' + "data.roots." + std::string(1100, 'k') + "=/p");
}

}  // namespace

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  defom::fuzz::maybe_write_seeds(write_seeds);
  // A file the fuzzed documents can include by its relative name.
  defom::fuzz::put_file(defom::fuzz::scratch_file("base.yaml"), kBase);
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string all(reinterpret_cast<const char*>(data), size);
  size_t end = all.find('\0');
  const std::string yaml = all.substr(0, end);
  std::vector<std::string> overrides;
  while (end != std::string::npos && overrides.size() < 16) {
    const size_t next = all.find('\0', end + 1);
    overrides.push_back(all.substr(end + 1, next == std::string::npos ? next : next - end - 1));
    end = next;
  }
  const std::string path = defom::fuzz::scratch_file("in.yaml");
  defom::fuzz::put_file(path, yaml);
  defom::Config cfg;
  try {
    cfg = defom::load_config({path}, overrides);
  } catch (const defom::ConfigError& e) {
    DEFOM_FUZZ_CHECK(std::string(e.what()).size() > 0, "empty message");
    return 0;
  }
  const std::string printed = defom::to_yaml(cfg);
  defom::Config again;
  try {
    defom::apply_yaml_text(again, printed, "<printed>");
    defom::validate(again);
  } catch (const defom::ConfigError& e) {
    DEFOM_FUZZ_CHECK(false,
                     std::string("printed config does not load: ") + e.what() + "\n" + printed);
  }
  DEFOM_FUZZ_CHECK(again == cfg, "printed config loads differently:\n" + printed + "\nvs\n" +
                                     defom::to_yaml(again));
  return 0;
}
