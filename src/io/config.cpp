// Configuration: defaults -> YAML files (with `include:`) -> `a.b=c` overrides -> validate.
// One table (fields()) lists every key once; parsing, printing, equality and the key list for
// "did you mean" suggestions all walk it, so a new field needs one line there (and its checks).
#include "io/config.h"

#include <yaml-cpp/yaml.h>

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <locale>
#include <set>
#include <sstream>
#include <variant>

#include "util/atomic_file.h"

namespace defom {
namespace {

namespace fs = std::filesystem;

using StringMap = std::map<std::string, std::string>;
using CustomMap = std::map<std::string, CustomDatasetConfig>;
using Accessor =
    std::variant<std::string& (*)(Config&), int& (*)(Config&), double& (*)(Config&),
                 bool& (*)(Config&), std::vector<int>& (*)(Config&),
                 std::vector<double>& (*)(Config&), std::vector<std::string>& (*)(Config&),
                 StringMap& (*)(Config&), CustomMap& (*)(Config&)>;

struct Field {
  const char* section;
  const char* name;
  Accessor get;
  std::string key() const { return std::string(section) + "." + name; }
};

// One table row: the key's section and name, and a function returning a reference to the field.
// clang-format off
#define DEFOM_FIELD(sec, field) \
  Field{#sec, #field, +[](Config& c) -> decltype((c.sec.field)) { return c.sec.field; }}
// clang-format on

const std::vector<Field>& fields() {
  static const std::vector<Field> table = {
      DEFOM_FIELD(model, dinov2_encoder),
      DEFOM_FIELD(model, idepth_scale),
      DEFOM_FIELD(model, hidden_dims),
      DEFOM_FIELD(model, corr_levels),
      DEFOM_FIELD(model, corr_radius),
      DEFOM_FIELD(model, scale_list),
      DEFOM_FIELD(model, scale_corr_radius),
      DEFOM_FIELD(model, n_downsample),
      DEFOM_FIELD(model, context_norm),
      DEFOM_FIELD(model, n_gru_layers),
      DEFOM_FIELD(model, use_defom_context),
      DEFOM_FIELD(model, use_defom_feature),
      DEFOM_FIELD(model, depth_init),
      DEFOM_FIELD(model, scale_update),
      DEFOM_FIELD(model, drop_path_rate),
      DEFOM_FIELD(model, dav2_checkpoint),
      DEFOM_FIELD(model, precision),
      DEFOM_FIELD(train, name),
      DEFOM_FIELD(train, batch_size),
      DEFOM_FIELD(train, lr),
      DEFOM_FIELD(train, wdecay),
      DEFOM_FIELD(train, num_steps),
      DEFOM_FIELD(train, image_size),
      DEFOM_FIELD(train, train_iters),
      DEFOM_FIELD(train, scale_iters),
      DEFOM_FIELD(train, train_datasets),
      DEFOM_FIELD(train, train_folds),
      DEFOM_FIELD(train, spatial_scale),
      DEFOM_FIELD(train, saturation_range),
      DEFOM_FIELD(train, img_gamma),
      DEFOM_FIELD(train, do_flip),
      DEFOM_FIELD(train, noyjitter),
      DEFOM_FIELD(train, clip_grad_norm),
      DEFOM_FIELD(train, bn_mode),
      DEFOM_FIELD(train, channels_last),
      DEFOM_FIELD(train, seed),
      DEFOM_FIELD(train, num_workers),
      DEFOM_FIELD(train, device),
      DEFOM_FIELD(train, restore_ckpt),
      DEFOM_FIELD(train, restore_strict),
      DEFOM_FIELD(train, checkpoint_dir),
      DEFOM_FIELD(train, log_dir),
      DEFOM_FIELD(train, val_freq),
      DEFOM_FIELD(train, save_latest_ckpt_freq),
      DEFOM_FIELD(train, save_ckpt_freq),
      DEFOM_FIELD(train, log_freq),
      DEFOM_FIELD(train, dist_timeout_s),
      DEFOM_FIELD(train, val_dataset),
      DEFOM_FIELD(eval, valid_iters),
      DEFOM_FIELD(eval, scale_iters),
      DEFOM_FIELD(eval, datasets),
      DEFOM_FIELD(eval, middlebury_res),
      DEFOM_FIELD(data, datasets_root),
      DEFOM_FIELD(data, roots),
      DEFOM_FIELD(data, custom),
  };
  return table;
}
#undef DEFOM_FIELD

// The keys of one data.custom.<name> entry, in printing order.
using CustomMember = std::variant<std::string CustomDatasetConfig::*, bool CustomDatasetConfig::*,
                                  double CustomDatasetConfig::*>;
struct CustomField {
  const char* name;
  CustomMember member;
};

const std::vector<CustomField>& custom_fields() {
  using C = CustomDatasetConfig;
  static const std::vector<CustomField> table = {
      {"list", &C::list},
      {"left", &C::left},
      {"right", &C::right},
      {"gt", &C::gt},
      {"mask", &C::mask},
      {"disparity", &C::disparity},
      {"sparse", &C::sparse},
      {"depth_scale", &C::depth_scale},
      {"fx", &C::fx},
      {"baseline", &C::baseline},
      {"mask_use", &C::mask_use},
      {"bad_threshold", &C::bad_threshold},
      {"max_disparity", &C::max_disparity},
  };
  return table;
}

const CustomField* find_custom_field(const std::string& name) {
  for (const CustomField& f : custom_fields())
    if (name == f.name) return &f;
  return nullptr;
}

std::vector<std::string> custom_field_names() {
  std::vector<std::string> names;
  for (const CustomField& f : custom_fields()) names.push_back(f.name);
  return names;
}

// Custom dataset names become part of keys (data.custom.<name>.<key>) and of dataset names
// (custom:<name>): letters, digits, '_' and '-' only.
bool valid_custom_name(const std::string& name) {
  if (name.empty() || name.size() > 128) return false;
  return std::all_of(name.begin(), name.end(), [](char ch) {
    return std::isalnum(static_cast<unsigned char>(ch)) || ch == '_' || ch == '-';
  });
}

const std::vector<std::string>& section_names() {
  static const std::vector<std::string> names = {"model", "train", "eval", "data"};
  return names;
}

const Field* find_field(const std::string& section, const std::string& name) {
  for (const Field& f : fields())
    if (section == f.section && name == f.name) return &f;
  return nullptr;
}

// ---------------------------------------------------------------------------------------------
// Suggestions

// Edit distance of a and b, or `bound` as soon as it is known to be at least `bound` (a row's
// minimum never decreases further down), so that nearest() need not finish hopeless candidates.
size_t levenshtein(const std::string& a, const std::string& b,
                   size_t bound = std::numeric_limits<size_t>::max()) {
  std::vector<size_t> prev(b.size() + 1), cur(b.size() + 1);
  for (size_t j = 0; j <= b.size(); ++j) prev[j] = j;
  for (size_t i = 1; i <= a.size(); ++i) {
    cur[0] = i;
    size_t row_min = cur[0];
    for (size_t j = 1; j <= b.size(); ++j) {
      const size_t subst = prev[j - 1] + (a[i - 1] == b[j - 1] ? 0 : 1);
      cur[j] = std::min({prev[j] + 1, cur[j - 1] + 1, subst});
      row_min = std::min(row_min, cur[j]);
    }
    if (row_min >= bound) return bound;
    std::swap(prev, cur);
  }
  return prev[b.size()];
}

// The first candidate at the smallest edit distance. Candidates that cannot beat the best so far
// (the length difference bounds the distance from below) are skipped: the suggestion cost was
// most of fuzz/fuzz_config's time on inputs full of unknown keys.
std::string nearest(const std::string& word, const std::vector<std::string>& candidates) {
  std::string best;
  size_t best_d = std::numeric_limits<size_t>::max();
  for (const std::string& c : candidates) {
    const size_t gap = word.size() > c.size() ? word.size() - c.size() : c.size() - word.size();
    if (gap >= best_d) continue;
    const size_t d = levenshtein(word, c, best_d);
    if (d < best_d) best_d = d, best = c;
  }
  return best;
}

std::string did_you_mean(const std::string& word, const std::vector<std::string>& candidates) {
  // No key or name is anywhere near this long; the edit distances would cost O(length) each
  // (a hostile multi-megabyte --set key took seconds; found by fuzz/fuzz_config).
  if (word.size() > 128) return std::string();
  const std::string best = nearest(word, candidates);
  return best.empty() ? std::string() : " (did you mean '" + best + "'?)";
}

// Keys of earlier versions: an unknown-key error says what replaced them.
std::string renamed_hint(const std::string& key) {
  if (key == "train.freeze_bn")
    return " (train.freeze_bn was replaced by train.bn_mode: true is 'frozen', false is 'train';"
           " see configs/sceneflow.yaml)";
  return std::string();
}

// Candidate full keys for an unknown key: every field, as section.name.
std::vector<std::string> key_candidates() {
  std::vector<std::string> keys;
  for (const Field& f : fields()) keys.push_back(f.key());
  return keys;
}

std::string unknown_key_hint(const std::string& key) {
  const std::string renamed = renamed_hint(key);
  return renamed.empty() ? did_you_mean(key, key_candidates()) : renamed;
}

// ---------------------------------------------------------------------------------------------
// Where a value came from, for messages.

struct Source {
  std::string origin;                      // file path, or "override 'a.b=c'"
  bool has_lines = true;                   // false for overrides: the value text has no useful line
  fs::path base_dir;                       // includes resolve against this
  std::vector<fs::path>* stack = nullptr;  // files being applied (include cycle detection)
  std::map<std::string, std::string>* provenance = nullptr;  // key -> where it was last set
};

std::string where(const Source& src, const YAML::Mark& mark) {
  if (!src.has_lines || mark.is_null()) return src.origin;
  return src.origin + ":" + std::to_string(mark.line + 1);
}

[[noreturn]] void fail(const std::string& message) { throw ConfigError(message); }

std::string flow_text(const YAML::Node& node) {
  YAML::Emitter e;
  e << YAML::Flow << node;
  return e.c_str();
}

std::string describe(const YAML::Node& node) {
  if (!node.IsDefined() || node.IsNull()) return "an empty value (null)";
  if (node.IsScalar()) {
    const bool quoted = node.Tag() == "!";
    return std::string(quoted ? "the quoted string " : "") + "'" + node.Scalar() + "'";
  }
  if (node.IsSequence()) return "a list " + flow_text(node);
  return "a mapping " + flow_text(node);
}

// The mark of a value; a null value (`key:` with nothing) has no position of its own.
YAML::Mark mark_of(const YAML::Node& value, const YAML::Node& key) {
  if (value.IsDefined() && !value.IsNull()) return value.Mark();
  return key.IsDefined() ? key.Mark() : YAML::Mark::null_mark();
}

// ---------------------------------------------------------------------------------------------
// Scalar parsing (strict: "1.5" is not an int, "yes" is a bool, a quoted "3" is a string).

struct Ctx {
  const Source& src;
  std::string key;
  YAML::Mark mark;
};

[[noreturn]] void type_error(const Ctx& ctx, const char* expected, const YAML::Node& node) {
  fail(where(ctx.src, ctx.mark) + ": wrong type for '" + ctx.key + "': expected " + expected +
       ", got " + describe(node));
}

bool is_plain_scalar(const YAML::Node& n) { return n.IsScalar() && n.Tag() != "!"; }

bool parse_int_text(const std::string& s, int& out) {
  const char* first = s.data();
  const char* last = s.data() + s.size();
  if (first != last && *first == '+') ++first;
  if (first == last) return false;
  const auto res = std::from_chars(first, last, out);
  return res.ec == std::errc() && res.ptr == last;
}

bool parse_double_text(const std::string& s, double& out) {
  static const std::set<std::string> pinf = {".inf", ".Inf", ".INF", "+.inf", "+.Inf", "+.INF"};
  static const std::set<std::string> ninf = {"-.inf", "-.Inf", "-.INF"};
  static const std::set<std::string> nan = {".nan", ".NaN", ".NAN"};
  if (pinf.count(s)) return out = std::numeric_limits<double>::infinity(), true;
  if (ninf.count(s)) return out = -std::numeric_limits<double>::infinity(), true;
  if (nan.count(s)) return out = std::numeric_limits<double>::quiet_NaN(), true;
  if (s.empty()) return false;
  // Only decimal notation: digits, sign, '.', exponent (no hex floats, no "inf" words).
  for (char c : s)
    if (!(std::isdigit(static_cast<unsigned char>(c)) || c == '+' || c == '-' || c == '.' ||
          c == 'e' || c == 'E'))
      return false;
  std::istringstream in(s);
  in.imbue(std::locale::classic());
  double v = 0;
  in >> std::noskipws >> v;
  if (!in || in.peek() != std::char_traits<char>::eof()) return false;
  out = v;
  return true;
}

int parse_int(const YAML::Node& n, const Ctx& ctx) {
  int v = 0;
  if (!is_plain_scalar(n) || !parse_int_text(n.Scalar(), v)) type_error(ctx, "an integer", n);
  return v;
}

double parse_double(const YAML::Node& n, const Ctx& ctx) {
  double v = 0;
  if (!is_plain_scalar(n) || !parse_double_text(n.Scalar(), v)) type_error(ctx, "a number", n);
  return v;
}

bool parse_bool(const YAML::Node& n, const Ctx& ctx) {
  static const std::set<std::string> yes = {"true", "True", "TRUE", "yes", "Yes",
                                            "YES",  "on",   "On",   "ON"};
  static const std::set<std::string> no = {"false", "False", "FALSE", "no", "No",
                                           "NO",    "off",   "Off",   "OFF"};
  if (is_plain_scalar(n)) {
    if (yes.count(n.Scalar())) return true;
    if (no.count(n.Scalar())) return false;
  }
  type_error(ctx, "a boolean (true or false)", n);
}

std::string parse_string(const YAML::Node& n, const Ctx& ctx) {
  if (n.IsNull()) return "";
  if (!n.IsScalar()) type_error(ctx, "a string", n);
  return n.Scalar();
}

template <class T, class ParseOne>
std::vector<T> parse_list(const YAML::Node& n, const Ctx& ctx, const char* expected,
                          ParseOne parse_one) {
  std::vector<T> out;
  if (n.IsNull()) return out;
  if (!n.IsSequence()) type_error(ctx, expected, n);
  for (size_t i = 0; i < n.size(); ++i) {
    const YAML::Node item = n[i];
    Ctx item_ctx{ctx.src, ctx.key + "[" + std::to_string(i) + "]",
                 item.Mark().is_null() ? ctx.mark : item.Mark()};
    out.push_back(parse_one(item, item_ctx));
  }
  return out;
}

void record(const Source& src, const std::string& key, const YAML::Mark& mark) {
  if (src.provenance) (*src.provenance)[key] = where(src, mark);
}

// Sets one data.roots entry.
void set_root(Config& cfg, const std::string& name, const YAML::Node& value, const Source& src,
              const YAML::Mark& mark) {
  const std::string key = "data.roots." + name;
  if (name.empty()) fail(where(src, mark) + ": empty dataset name in 'data.roots'");
  Ctx ctx{src, key, mark};
  cfg.data.roots[name] = parse_string(value, ctx);
  record(src, key, mark);
}

// Merges a mapping into data.roots.
void merge_roots(Config& cfg, const YAML::Node& value, const Source& src, const YAML::Mark& mark) {
  if (value.IsNull()) return;
  if (!value.IsMap()) {
    Ctx ctx{src, "data.roots", mark};
    type_error(ctx, "a mapping from dataset name to path (e.g. {kitti15: /data/KITTI15})", value);
  }
  for (const auto& kv : value) {
    if (!kv.first.IsScalar())
      fail(where(src, kv.first.Mark()) + ": 'data.roots' keys must be dataset names, got " +
           describe(kv.first));
    set_root(cfg, kv.first.Scalar(), kv.second, src, mark_of(kv.second, kv.first));
  }
}

std::string scalar_key(const YAML::Node& key, const Source& src, const std::string& context) {
  if (!key.IsScalar())
    fail(where(src, key.Mark()) + ": " + context + " keys must be plain names, got " +
         describe(key));
  return key.Scalar();
}

// Sets one key of a data.custom entry (creating the entry with its defaults).
void set_custom_key(Config& cfg, const std::string& name, const std::string& key,
                    const YAML::Node& value, const Source& src, const YAML::Mark& mark) {
  const std::string full = "data.custom." + name + "." + key;
  const CustomField* field = find_custom_field(key);
  if (!field)
    fail(where(src, mark) + ": unknown key '" + full + "'" +
         did_you_mean(key, custom_field_names()) + "; a custom dataset has the keys " + [] {
           std::string all;
           for (const CustomField& f : custom_fields())
             all += (all.empty() ? "" : ", ") + std::string(f.name);
           return all;
         }());
  CustomDatasetConfig& entry = cfg.data.custom[name];
  const Ctx ctx{src, full, mark};
  std::visit(
      [&](auto member) {
        auto& target = entry.*member;
        using T = std::decay_t<decltype(target)>;
        if constexpr (std::is_same_v<T, std::string>) {
          target = parse_string(value, ctx);
        } else if constexpr (std::is_same_v<T, bool>) {
          target = parse_bool(value, ctx);
        } else {
          static_assert(std::is_same_v<T, double>);
          target = parse_double(value, ctx);
        }
      },
      field->member);
  record(src, full, mark);
}

void check_custom_name(const std::string& name, const Source& src, const YAML::Mark& mark) {
  if (!valid_custom_name(name))
    fail(where(src, mark) + ": custom dataset name '" + name +
         "' in 'data.custom': use letters, digits, '_' and '-' only");
}

// One data.custom.<name> entry: a mapping of its keys (merged key by key into the entry).
void merge_custom_entry(Config& cfg, const std::string& name, const YAML::Node& value,
                        const Source& src, const YAML::Mark& mark) {
  check_custom_name(name, src, mark);
  cfg.data.custom[name];  // declared, even with every key at its default
  if (value.IsNull()) return;
  if (!value.IsMap()) {
    Ctx ctx{src, "data.custom." + name, mark};
    type_error(ctx, "a mapping of keys (e.g. {list: datasets/myrig/train.txt, disparity: png16})",
               value);
  }
  std::set<std::string> seen;
  for (const auto& kv : value) {
    const std::string key = scalar_key(kv.first, src, "'data.custom." + name + "'");
    if (!seen.insert(key).second)
      fail(where(src, kv.first.Mark()) + ": key 'data.custom." + name + "." + key +
           "' appears twice");
    set_custom_key(cfg, name, key, kv.second, src, mark_of(kv.second, kv.first));
  }
}

// Merges a mapping name -> entry into data.custom.
void merge_custom(Config& cfg, const YAML::Node& value, const Source& src, const YAML::Mark& mark) {
  if (value.IsNull()) return;
  if (!value.IsMap()) {
    Ctx ctx{src, "data.custom", mark};
    type_error(ctx, "a mapping from dataset name to its keys (e.g. {myrig: {list: train.txt}})",
               value);
  }
  for (const auto& kv : value) {
    if (!kv.first.IsScalar())
      fail(where(src, kv.first.Mark()) + ": 'data.custom' keys must be dataset names, got " +
           describe(kv.first));
    merge_custom_entry(cfg, kv.first.Scalar(), kv.second, src, mark_of(kv.second, kv.first));
  }
}

void set_field(Config& cfg, const Field& field, const YAML::Node& value, const Source& src,
               const YAML::Mark& mark) {
  const Ctx ctx{src, field.key(), mark};
  std::visit(
      [&](auto get) {
        auto& target = get(cfg);
        using T = std::decay_t<decltype(target)>;
        if constexpr (std::is_same_v<T, std::string>) {
          target = parse_string(value, ctx);
        } else if constexpr (std::is_same_v<T, int>) {
          target = parse_int(value, ctx);
        } else if constexpr (std::is_same_v<T, double>) {
          target = parse_double(value, ctx);
        } else if constexpr (std::is_same_v<T, bool>) {
          target = parse_bool(value, ctx);
        } else if constexpr (std::is_same_v<T, std::vector<int>>) {
          target = parse_list<int>(value, ctx, "a list of integers (e.g. [1, 2])", parse_int);
        } else if constexpr (std::is_same_v<T, std::vector<double>>) {
          target =
              parse_list<double>(value, ctx, "a list of numbers (e.g. [0.5, 1.0])", parse_double);
        } else if constexpr (std::is_same_v<T, std::vector<std::string>>) {
          target =
              parse_list<std::string>(value, ctx, "a list of strings (e.g. [a, b])", parse_string);
        } else if constexpr (std::is_same_v<T, CustomMap>) {
          merge_custom(cfg, value, src, mark);
          return;
        } else {
          static_assert(std::is_same_v<T, StringMap>);
          merge_roots(cfg, value, src, mark);
          return;
        }
        record(src, field.key(), mark);
      },
      field.get);
}

// ---------------------------------------------------------------------------------------------
// Documents and includes

void apply_file(Config& cfg, const fs::path& path, const std::string& shown, const Source* parent,
                const YAML::Mark& include_mark, std::vector<fs::path>& stack,
                std::map<std::string, std::string>* provenance);

void apply_includes(Config& cfg, const YAML::Node& value, const YAML::Node& key,
                    const Source& src) {
  std::vector<YAML::Node> items;
  if (value.IsScalar()) {
    items.push_back(value);
  } else if (value.IsSequence()) {
    for (const auto& item : value) items.push_back(item);
  } else if (!value.IsNull()) {
    fail(where(src, mark_of(value, key)) +
         ": 'include' expects a file name or a list of file names, got " + describe(value));
  }
  for (const YAML::Node& item : items) {
    if (!item.IsScalar() || item.Scalar().empty())
      fail(where(src, mark_of(item, key)) + ": 'include' expects file names, got " +
           describe(item));
    fs::path p(item.Scalar());
    if (p.is_relative()) p = src.base_dir / p;
    std::vector<fs::path> local_stack;
    apply_file(cfg, p, item.Scalar(), &src, mark_of(item, key),
               src.stack ? *src.stack : local_stack, src.provenance);
  }
}

void apply_document(Config& cfg, const YAML::Node& root, const Source& src) {
  if (!root.IsDefined() || root.IsNull()) return;  // an empty file changes nothing
  if (!root.IsMap())
    fail(where(src, root.Mark()) +
         ": expected a mapping with the sections model, train, eval, data (and optionally "
         "include) at the top level, got " +
         describe(root));

  std::vector<std::string> top = section_names();
  top.push_back("include");

  // Pass 1: check the top-level keys; apply includes first (the file's own keys win).
  std::set<std::string> seen;
  for (const auto& kv : root) {
    const std::string name = scalar_key(kv.first, src, "top-level");
    if (std::find(top.begin(), top.end(), name) == top.end())
      fail(where(src, kv.first.Mark()) + ": unknown section '" + name + "'" +
           did_you_mean(name, top) + "; the sections are model, train, eval, data");
    if (!seen.insert(name).second)
      fail(where(src, kv.first.Mark()) + ": section '" + name + "' appears twice");
    if (name == "include") apply_includes(cfg, kv.second, kv.first, src);
  }

  // Pass 2: the sections.
  for (const auto& kv : root) {
    const std::string section = kv.first.Scalar();
    if (section == "include") continue;
    const YAML::Node& body = kv.second;
    if (body.IsNull()) continue;
    if (!body.IsMap())
      fail(where(src, mark_of(body, kv.first)) + ": section '" + section +
           "' must be a mapping of keys, got " + describe(body));
    std::set<std::string> keys_seen;
    for (const auto& entry : body) {
      const std::string name = scalar_key(entry.first, src, "'" + section + "'");
      const std::string key = section + "." + name;
      if (!keys_seen.insert(name).second)
        fail(where(src, entry.first.Mark()) + ": key '" + key + "' appears twice");
      const Field* field = find_field(section, name);
      if (!field)
        fail(where(src, entry.first.Mark()) + ": unknown key '" + key + "'" +
             unknown_key_hint(key));
      set_field(cfg, *field, entry.second, src, mark_of(entry.second, entry.first));
    }
  }
}

YAML::Node parse_yaml(const std::string& text, const std::string& origin) {
  try {
    return YAML::Load(text);
  } catch (const YAML::Exception& e) {
    std::string w = origin;
    if (!e.mark.is_null()) w += ":" + std::to_string(e.mark.line + 1);
    fail(w + ": YAML syntax error: " + e.msg);
  }
}

fs::path normalized(const fs::path& p) {
  std::error_code ec;
  fs::path abs = fs::weakly_canonical(fs::absolute(p, ec), ec);
  return ec ? p.lexically_normal() : abs;
}

std::string read_text(const fs::path& path, const std::string& context) {
  std::error_code ec;
  if (!fs::is_regular_file(path, ec))
    fail(context + "cannot read config file '" + path.string() +
         "': " + (fs::exists(path, ec) ? "not a regular file" : "no such file"));
  std::ifstream in(path, std::ios::binary);
  if (!in) fail(context + "cannot open config file '" + path.string() + "'");
  std::ostringstream ss;
  ss << in.rdbuf();
  if (in.bad()) fail(context + "error reading config file '" + path.string() + "'");
  return ss.str();
}

void apply_text(Config& cfg, const std::string& text, const std::string& origin,
                const fs::path& file, std::vector<fs::path>& stack,
                std::map<std::string, std::string>* provenance) {
  Source src;
  src.origin = origin;
  src.base_dir = file.empty() ? fs::path() : file.parent_path();
  src.stack = &stack;
  src.provenance = provenance;
  apply_document(cfg, parse_yaml(text, origin), src);
}

void apply_file(Config& cfg, const fs::path& path, const std::string& shown, const Source* parent,
                const YAML::Mark& include_mark, std::vector<fs::path>& stack,
                std::map<std::string, std::string>* provenance) {
  const std::string context =
      parent ? where(*parent, include_mark) + ": in 'include: " + shown + "': " : std::string();
  const fs::path canon = normalized(path);
  if (std::find(stack.begin(), stack.end(), canon) != stack.end()) {
    std::string chain;
    for (const fs::path& p : stack) chain += p.string() + " -> ";
    fail(context + "include cycle: " + chain + canon.string());
  }
  if (stack.size() >= 32) fail(context + "includes nested more than 32 deep");
  const std::string text = read_text(path, context);
  stack.push_back(canon);
  apply_text(cfg, text, path.string(), path, stack, provenance);
  stack.pop_back();
}

void apply_override_impl(Config& cfg, const std::string& assignment,
                         std::map<std::string, std::string>* provenance) {
  const std::string shown = "override '" + assignment + "'";
  const size_t eq = assignment.find('=');
  if (eq == std::string::npos)
    fail(shown + ": expected KEY=VALUE (e.g. train.lr=1e-4 or model.hidden_dims=[128,128,128])");
  auto trim = [](std::string s) {
    const char* ws = " \t\r\n";
    s.erase(0, s.find_first_not_of(ws));
    s.erase(s.find_last_not_of(ws) + 1);
    return s;
  };
  const std::string key = trim(assignment.substr(0, eq));
  const std::string value_text = assignment.substr(eq + 1);
  if (key.empty()) fail(shown + ": the key before '=' is empty");

  std::vector<std::string> parts;
  for (size_t start = 0;;) {
    const size_t dot = key.find('.', start);
    parts.push_back(key.substr(start, dot == std::string::npos ? std::string::npos : dot - start));
    if (dot == std::string::npos) break;
    start = dot + 1;
  }
  const auto& sections = section_names();
  if (std::find(sections.begin(), sections.end(), parts[0]) == sections.end() || parts.size() < 2 ||
      parts[1].empty())
    fail(shown + ": unknown key '" + key + "'" + did_you_mean(key, key_candidates()) +
         "; keys are section.name, e.g. train.lr");

  Source src;
  src.origin = shown;
  src.has_lines = false;
  src.provenance = provenance;
  const YAML::Node value = parse_yaml(value_text, shown + " (value)");
  const YAML::Mark nomark = YAML::Mark::null_mark();

  if (parts[0] == "data" && parts[1] == "custom" && parts.size() > 2) {
    if (parts.size() > 4)
      fail(shown + ": '" + key + "': custom dataset keys are data.custom.<name>.<key>");
    check_custom_name(parts[2], src, nomark);
    if (parts.size() == 3) {
      merge_custom_entry(cfg, parts[2], value, src, nomark);
    } else {
      set_custom_key(cfg, parts[2], parts[3], value, src, nomark);
    }
    return;
  }
  if (parts[0] == "data" && parts[1] == "roots" && parts.size() > 2) {
    std::string name = parts[2];
    for (size_t i = 3; i < parts.size(); ++i) name += "." + parts[i];
    set_root(cfg, name, value, src, nomark);
    return;
  }
  const Field* field = find_field(parts[0], parts[1]);
  if (!field) fail(shown + ": unknown key '" + key + "'" + unknown_key_hint(key));
  if (parts.size() > 2)
    fail(shown + ": '" + field->key() + "' has no sub-keys; set it as a whole (e.g. " +
         field->key() + "=[...])");
  set_field(cfg, *field, value, src, nomark);
}

// ---------------------------------------------------------------------------------------------
// Printing

std::string format_double(double v) {
  if (std::isnan(v)) return ".nan";
  if (std::isinf(v)) return v > 0 ? ".inf" : "-.inf";
  char buf[64];
  if (v == std::floor(v) && std::fabs(v) < 1e15) {
    std::snprintf(buf, sizeof buf, "%.1f", v);  // integral values: "200000.0", not "2e+05"
    return buf;
  }
  for (int precision = 1; precision <= 17; ++precision) {
    std::snprintf(buf, sizeof buf, "%.*g", precision, v);
    double back = 0;
    if (parse_double_text(buf, back) && back == v) break;
  }
  // Keep a '.' in the mantissa ("1.0e-05", not "1e-05") so YAML 1.1 readers (PyYAML) also see
  // a float.
  std::string s = buf;
  const size_t e = s.find('e');
  if (s.find('.') == std::string::npos) s.insert(e == std::string::npos ? s.size() : e, ".0");
  return s;
}

// Plain when unambiguous, otherwise double-quoted with escapes.
std::string format_string(const std::string& s) {
  auto safe_char = [](char c) {
    return std::isalnum(static_cast<unsigned char>(c)) || c == '_' || c == '.' || c == '/' ||
           c == '-' || c == '+';
  };
  bool plain =
      !s.empty() && s != "null" && s != "Null" && s != "NULL" &&
      (std::isalnum(static_cast<unsigned char>(s[0])) || s[0] == '_' || s[0] == '.' || s[0] == '/');
  for (char c : s) plain = plain && safe_char(c);
  if (plain) return s;
  std::string out = "\"";
  for (unsigned char c : s) {
    switch (c) {
      case '"':
        out += "\\\"";
        break;
      case '\\':
        out += "\\\\";
        break;
      case '\n':
        out += "\\n";
        break;
      case '\t':
        out += "\\t";
        break;
      case '\r':
        out += "\\r";
        break;
      default:
        if (c < 0x20 || c == 0x7f) {
          char buf[8];
          std::snprintf(buf, sizeof buf, "\\x%02x", c);
          out += buf;
        } else {
          out += static_cast<char>(c);
        }
    }
  }
  return out + "\"";
}

template <class T, class F>
std::string format_list(const std::vector<T>& v, F format_one) {
  std::string out = "[";
  for (size_t i = 0; i < v.size(); ++i) out += (i ? ", " : "") + format_one(v[i]);
  return out + "]";
}

// The value of one key of a custom dataset entry as YAML text.
std::string format_custom_value(const CustomDatasetConfig& entry, const CustomField& f) {
  return std::visit(
      [&](auto member) -> std::string {
        const auto& v = entry.*member;
        using T = std::decay_t<decltype(v)>;
        if constexpr (std::is_same_v<T, std::string>) {
          return format_string(v);
        } else if constexpr (std::is_same_v<T, bool>) {
          return v ? "true" : "false";
        } else {
          return format_double(v);
        }
      },
      f.member);
}

// The value of one field as YAML text (a map is printed in flow style).
std::string format_value(const Config& cfg, const Field& field) {
  return std::visit(
      [&](auto get) -> std::string {
        const auto& v = get(const_cast<Config&>(cfg));
        using T = std::decay_t<decltype(v)>;
        if constexpr (std::is_same_v<T, std::string>) {
          return format_string(v);
        } else if constexpr (std::is_same_v<T, int>) {
          return std::to_string(v);
        } else if constexpr (std::is_same_v<T, double>) {
          return format_double(v);
        } else if constexpr (std::is_same_v<T, bool>) {
          return v ? "true" : "false";
        } else if constexpr (std::is_same_v<T, std::vector<int>>) {
          return format_list(v, [](int x) { return std::to_string(x); });
        } else if constexpr (std::is_same_v<T, std::vector<double>>) {
          return format_list(v, format_double);
        } else if constexpr (std::is_same_v<T, std::vector<std::string>>) {
          return format_list(v, format_string);
        } else if constexpr (std::is_same_v<T, CustomMap>) {
          std::string out = "{";
          bool first = true;
          for (const auto& [k, entry] : v) {
            out += (first ? "" : ", ") + format_string(k) + ": {";
            bool first_key = true;
            for (const CustomField& f : custom_fields()) {
              out += (first_key ? "" : ", ") + std::string(f.name) + ": " +
                     format_custom_value(entry, f);
              first_key = false;
            }
            out += "}";
            first = false;
          }
          return out + "}";
        } else {
          std::string out = "{";
          bool first = true;
          for (const auto& [k, val] : v) {
            out += (first ? "" : ", ") + format_string(k) + ": " + format_string(val);
            first = false;
          }
          return out + "}";
        }
      },
      field.get);
}

// ---------------------------------------------------------------------------------------------
// Validation

struct Problem {
  std::string key;
  std::string message;
};

class Checker {
 public:
  void add(const std::string& key, const std::string& message) {
    problems_.push_back({key, message});
  }
  template <class T>
  void one_of(const std::string& key, const T& value, const std::vector<T>& allowed,
              const std::string& what) {
    if (std::find(allowed.begin(), allowed.end(), value) == allowed.end()) add(key, what);
  }
  void range(const std::string& key, long long v, long long lo, long long hi,
             const std::string& extra = "") {
    if (v < lo || v > hi)
      add(key, "must be between " + std::to_string(lo) + " and " + std::to_string(hi) + extra);
  }
  void at_least(const std::string& key, long long v, long long lo, const std::string& extra = "") {
    if (v < lo) add(key, "must be >= " + std::to_string(lo) + extra);
  }
  void positive(const std::string& key, double v) {
    if (!(v > 0)) add(key, "must be > 0");
  }
  void two_values(const std::string& key, const std::vector<double>& v, const char* what) {
    if (v.size() != 2)
      add(key, std::string("must be two values ") + what + ", got " + std::to_string(v.size()));
    else if (v[0] > v[1])
      add(key, "the first value (min) must not exceed the second (max)");
  }
  const std::vector<Problem>& problems() const { return problems_; }

 private:
  std::vector<Problem> problems_;
};

std::string join(const std::vector<std::string>& v, const std::string& sep) {
  std::string out;
  for (size_t i = 0; i < v.size(); ++i) out += (i ? sep : "") + v[i];
  return out;
}

// A dataset name of train.train_datasets / eval.datasets / train.val_dataset: a known name, or
// custom:<name> of a data.custom entry.
void check_dataset_name(Checker& c, const std::string& key, const std::string& ds,
                        const std::vector<std::string>& known, const DataConfig& d) {
  if (is_custom_dataset(ds)) {
    const std::string name = custom_dataset_key(ds);
    if (d.custom.count(name)) return;
    std::vector<std::string> declared;
    for (const auto& kv : d.custom) declared.push_back(kv.first);
    c.add(key, "custom dataset '" + ds + "' is not declared: add data.custom." +
                   (name.empty() ? std::string("<name>") : name) + " (list or globs)" +
                   (declared.empty()
                        ? std::string(" (none are declared)")
                        : did_you_mean(name, declared) + "; declared: " + join(declared, ", ")));
    return;
  }
  if (std::find(known.begin(), known.end(), ds) == known.end())
    c.add(key, "unknown dataset '" + ds + "'" + did_you_mean(ds, known) +
                   "; known: " + join(known, ", ") + ", or custom:<name> of data.custom");
}

void check_custom(Checker& c, const std::string& name, const CustomDatasetConfig& cd) {
  const std::string k = "data.custom." + name + ".";
  if (!valid_custom_name(name))
    c.add("data.custom", "dataset name '" + name + "': use letters, digits, '_' and '-' only");
  const bool globs = !cd.left.empty() || !cd.right.empty() || !cd.gt.empty() || !cd.mask.empty();
  if (cd.list.empty() && !globs)
    c.add(k + "list", "declares no samples: give a list file (list) or left and right globs");
  if (!cd.list.empty() && globs)
    c.add(k + "list", "give either a list file or globs (left, right, gt, mask), not both");
  if (globs && cd.left.empty()) c.add(k + "left", "the globs need left (and right)");
  if (globs && cd.right.empty()) c.add(k + "right", "the globs need right (and left)");
  if (!cd.mask.empty() && cd.list.empty() && cd.gt.empty())
    c.add(k + "mask", "a mask glob needs a gt glob");
  c.one_of<std::string>(k + "disparity", cd.disparity,
                        {"pfm", "png16", "png8", "npy", "exr", "depth"},
                        "must be one of pfm, png16, png8, npy, exr, depth");
  c.one_of<std::string>(k + "mask_use", cd.mask_use, {"valid", "noc"},
                        "must be valid (mask 0 = no ground truth) or noc (an evaluation region)");
  for (const auto& [key, v] : {std::pair<const char*, double>{"depth_scale", cd.depth_scale},
                               {"fx", cd.fx},
                               {"baseline", cd.baseline},
                               {"bad_threshold", cd.bad_threshold},
                               {"max_disparity", cd.max_disparity}}) {
    if (!std::isfinite(v)) c.add(k + key, "must be a finite number (not nan or inf)");
  }
  if (cd.disparity == "depth") {
    c.positive(k + "depth_scale", cd.depth_scale);
    if (!(cd.fx > 0)) c.add(k + "fx", "must be > 0 (focal length in pixels) for disparity: depth");
    if (!(cd.baseline > 0)) c.add(k + "baseline", "must be > 0 (metres) for disparity: depth");
  }
  if (!(cd.bad_threshold >= 0)) c.add(k + "bad_threshold", "must be >= 0 (0 = the default)");
  if (!(cd.max_disparity >= 0)) c.add(k + "max_disparity", "must be >= 0 (0 = the default)");
}

std::vector<Problem> check(const Config& cfg) {
  Checker c;
  const ModelConfig& m = cfg.model;
  const TrainConfig& t = cfg.train;
  const EvalConfig& e = cfg.eval;
  const DataConfig& d = cfg.data;

  // Non-finite numbers anywhere.
  for (const Field& f : fields()) {
    std::visit(
        [&](auto get) {
          const auto& v = get(const_cast<Config&>(cfg));
          using T = std::decay_t<decltype(v)>;
          if constexpr (std::is_same_v<T, double>) {
            if (!std::isfinite(v)) c.add(f.key(), "must be a finite number (not nan or inf)");
          } else if constexpr (std::is_same_v<T, std::vector<double>>) {
            for (double x : v)
              if (!std::isfinite(x)) {
                c.add(f.key(), "every value must be a finite number (not nan or inf)");
                break;
              }
          }
        },
        f.get);
  }

  // model
  c.one_of<std::string>("model.dinov2_encoder", m.dinov2_encoder, {"vits", "vitb", "vitl", "vitg"},
                        "must be one of vits, vitb, vitl, vitg");
  c.one_of<std::string>("model.context_norm", m.context_norm,
                        {"batch", "group", "instance", "none"},
                        "must be one of batch, group, instance, none");
  c.range("model.corr_levels", m.corr_levels, 1, 4);
  c.at_least("model.corr_radius", m.corr_radius, 1);
  c.at_least("model.scale_corr_radius", m.scale_corr_radius, 0);
  if (m.scale_list.empty()) c.add("model.scale_list", "must not be empty");
  for (double s : m.scale_list)
    if (!(s > 0)) {
      c.add("model.scale_list", "every scale must be > 0");
      break;
    }
  c.range("model.n_downsample", m.n_downsample, 2, 3,
          " (the reference supports 2 (1/4 resolution) and 3 (1/8))");
  c.range("model.n_gru_layers", m.n_gru_layers, 1, 3);
  if (m.hidden_dims.size() != 3)
    c.add("model.hidden_dims", "must have exactly 3 values (1/4, 1/8, 1/16 GRU widths), got " +
                                   std::to_string(m.hidden_dims.size()));
  for (int h : m.hidden_dims)
    if (h <= 0) {
      c.add("model.hidden_dims", "every width must be > 0");
      break;
    }
  c.positive("model.idepth_scale", m.idepth_scale);
  if (!(m.drop_path_rate >= 0 && m.drop_path_rate < 1))
    c.add("model.drop_path_rate", "must be in [0, 1)");
  c.one_of<std::string>("model.precision", m.precision, {"fp32", "bf16"}, "must be fp32 or bf16");
  if (!m.scale_update && (t.scale_iters > 0 || e.scale_iters > 0))
    c.add("model.scale_update",
          "is false but train.scale_iters = " + std::to_string(t.scale_iters) +
              " and eval.scale_iters = " + std::to_string(e.scale_iters) +
              ": without the scale update block there are no scale iterations; set "
              "train.scale_iters and eval.scale_iters to 0 (or model.scale_update to true)");

  // train
  if (t.name.empty()) c.add("train.name", "must not be empty (it names the checkpoint files)");
  c.at_least("train.batch_size", t.batch_size, 1);
  c.positive("train.lr", t.lr);
  if (!(t.wdecay >= 0)) c.add("train.wdecay", "must be >= 0");
  c.at_least("train.num_steps", t.num_steps, 1);
  if (t.image_size.size() != 2)
    c.add("train.image_size",
          "must be two values [height, width], got " + std::to_string(t.image_size.size()));
  else if (t.image_size[0] <= 0 || t.image_size[1] <= 0 || t.image_size[0] % 32 != 0 ||
           t.image_size[1] % 32 != 0)
    c.add("train.image_size",
          "both values must be positive multiples of 32 (the coarsest GRU level is 1/16 of the "
          "input at n_downsample 2 and 1/32 at 3; the reference pads to 32 too)");
  c.at_least("train.train_iters", t.train_iters, 1);
  if (t.scale_iters < 0 || t.scale_iters > t.train_iters)
    c.add("train.scale_iters",
          "must be between 0 and train.train_iters (" + std::to_string(t.train_iters) + ")");
  if (t.train_datasets.empty()) c.add("train.train_datasets", "must name at least one dataset");
  for (const std::string& ds : t.train_datasets)
    check_dataset_name(c, "train.train_datasets", ds, known_train_datasets(), d);
  if (t.train_folds.size() != 1 && t.train_folds.size() != t.train_datasets.size())
    c.add("train.train_folds", "must have one entry per dataset in train.train_datasets (" +
                                   std::to_string(t.train_datasets.size()) +
                                   ") or a single entry for all, got " +
                                   std::to_string(t.train_folds.size()));
  for (int f : t.train_folds)
    if (f < 1) {
      c.add("train.train_folds", "every fold (repeat count) must be >= 1");
      break;
    }
  c.two_values("train.spatial_scale", t.spatial_scale, "[min, max] (log2 scale range)");
  c.two_values("train.saturation_range", t.saturation_range, "[min, max]");
  if (t.saturation_range.size() == 2 && t.saturation_range[0] < 0)
    c.add("train.saturation_range", "must not be negative");
  if (!t.img_gamma.empty()) {
    c.two_values("train.img_gamma", t.img_gamma, "[min, max] (or [] for off)");
    for (double g : t.img_gamma)
      if (!(g > 0)) {
        c.add("train.img_gamma", "every gamma must be > 0");
        break;
      }
  }
  c.one_of<std::string>("train.do_flip", t.do_flip, {"", "h", "v"}, "must be \"\" (off), h or v");
  c.positive("train.clip_grad_norm", t.clip_grad_norm);
  c.one_of<std::string>("train.bn_mode", t.bn_mode, {"train", "frozen", "until_validation"},
                        "must be train, frozen or until_validation");
  c.at_least("train.num_workers", t.num_workers, 0);
  {
    const std::string& dev = t.device;
    bool ok = dev == "cpu" || dev == "cuda";
    if (!ok && dev.rfind("cuda:", 0) == 0 && dev.size() > 5) {
      ok = std::all_of(dev.begin() + 5, dev.end(),
                       [](char ch) { return std::isdigit(static_cast<unsigned char>(ch)); });
    }
    if (!ok) c.add("train.device", "must be cpu, cuda or cuda:<index>");
  }
  if (t.checkpoint_dir.empty()) c.add("train.checkpoint_dir", "must not be empty");
  if (t.log_dir.empty()) c.add("train.log_dir", "must not be empty");
  c.at_least("train.val_freq", t.val_freq, 1);
  c.at_least("train.save_latest_ckpt_freq", t.save_latest_ckpt_freq, 1);
  c.at_least("train.save_ckpt_freq", t.save_ckpt_freq, 1);
  c.at_least("train.log_freq", t.log_freq, 1);
  c.at_least("train.dist_timeout_s", t.dist_timeout_s, 1);

  // eval
  c.at_least("eval.valid_iters", e.valid_iters, 1);
  if (e.scale_iters < 0 || e.scale_iters > e.valid_iters)
    c.add("eval.scale_iters",
          "must be between 0 and eval.valid_iters (" + std::to_string(e.valid_iters) + ")");
  for (const std::string& ds : e.datasets)
    check_dataset_name(c, "eval.datasets", ds, known_eval_datasets(), d);
  if (!t.val_dataset.empty())
    check_dataset_name(c, "train.val_dataset", t.val_dataset, known_eval_datasets(), d);
  c.one_of<std::string>("eval.middlebury_res", e.middlebury_res, {"F", "H", "Q"},
                        "must be F, H or Q (full, half, quarter resolution)");

  // data
  if (d.datasets_root.empty()) c.add("data.datasets_root", "must not be empty");
  for (const auto& kv : d.roots)
    if (kv.first.empty()) c.add("data.roots", "has an entry with an empty dataset name");
  for (const auto& [name, cd] : d.custom) check_custom(c, name, cd);

  return c.problems();
}

std::string value_of_key(const Config& cfg, const std::string& key) {
  for (const Field& f : fields())
    if (f.key() == key) return format_value(cfg, f);
  const std::string prefix = "data.custom.";
  if (key.rfind(prefix, 0) == 0) {  // data.custom.<name>.<key>
    const std::string rest = key.substr(prefix.size());
    const size_t dot = rest.find('.');
    const auto it = cfg.data.custom.find(rest.substr(0, dot));
    if (it != cfg.data.custom.end() && dot != std::string::npos) {
      if (const CustomField* f = find_custom_field(rest.substr(dot + 1)))
        return format_custom_value(it->second, *f);
    }
  }
  return "";
}

[[noreturn]] void throw_problems(const Config& cfg, const std::vector<Problem>& problems,
                                 const std::map<std::string, std::string>* provenance) {
  std::vector<std::string> lines;
  for (const Problem& p : problems) {
    std::string line = p.key + " = " + value_of_key(cfg, p.key);
    if (provenance) {
      auto it = provenance->find(p.key);
      if (it != provenance->end()) line += " (set at " + it->second + ")";
    }
    lines.push_back(line + ": " + p.message);
  }
  if (lines.size() == 1) fail("invalid configuration: " + lines[0]);
  fail("invalid configuration (" + std::to_string(lines.size()) + " problems):\n  " +
       join(lines, "\n  "));
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// Public API

const std::vector<std::string>& known_train_datasets() {
  static const std::vector<std::string> names = {
      "sceneflow",       "kitti12",         "kitti15",
      "eth3d",           "sintel_stereo",   "falling_things",
      "tartan_air",      "carla_highres",   "irs",
      "crestereo",       "instereo2k",      "booster",
      "3dkenburns",      "vkitti2",         "middlebury_F",
      "middlebury_H",    "middlebury_Q",    "middlebury_2005",
      "middlebury_2006", "middlebury_2014", "middlebury_2021"};
  return names;
}

const std::vector<std::string>& known_eval_datasets() {
  static const std::vector<std::string> names = {"things",       "kitti12",     "kitti15",
                                                 "eth3d",        "middlebury",  "middlebury_F",
                                                 "middlebury_H", "middlebury_Q"};
  return names;
}

std::vector<std::string> config_keys() { return key_candidates(); }

bool operator==(const CustomDatasetConfig& a, const CustomDatasetConfig& b) {
  for (const CustomField& f : custom_fields()) {
    const bool same = std::visit([&](auto member) { return a.*member == b.*member; }, f.member);
    if (!same) return false;
  }
  return true;
}

bool operator==(const Config& a, const Config& b) {
  for (const Field& f : fields()) {
    const bool same = std::visit(
        [&](auto get) {
          const auto& va = get(const_cast<Config&>(a));
          const auto& vb = get(const_cast<Config&>(b));
          return va == vb;
        },
        f.get);
    if (!same) return false;
  }
  return true;
}

Config load_config(const std::vector<std::string>& files,
                   const std::vector<std::string>& overrides) {
  Config cfg;
  std::map<std::string, std::string> provenance;
  for (const std::string& file : files) {
    std::vector<fs::path> stack;
    apply_file(cfg, file, file, nullptr, YAML::Mark::null_mark(), stack, &provenance);
  }
  for (const std::string& o : overrides) apply_override_impl(cfg, o, &provenance);
  const std::vector<Problem> problems = check(cfg);
  if (!problems.empty()) throw_problems(cfg, problems, &provenance);
  return cfg;
}

void apply_yaml_text(Config& cfg, const std::string& yaml_text, const std::string& origin) {
  // Includes resolve next to origin (taken as a path; a bare name means the working directory);
  // when origin is an existing file it also joins the include-cycle check.
  std::vector<fs::path> stack;
  const fs::path file(origin);
  std::error_code ec;
  if (!origin.empty() && fs::is_regular_file(file, ec)) stack.push_back(normalized(file));
  Config updated = cfg;  // all or nothing: cfg is unchanged when this throws
  apply_text(updated, yaml_text, origin, file, stack, nullptr);
  cfg = std::move(updated);
}

void apply_override(Config& cfg, const std::string& assignment) {
  Config updated = cfg;  // all or nothing: cfg is unchanged when this throws
  apply_override_impl(updated, assignment, nullptr);
  cfg = std::move(updated);
}

void validate(const Config& cfg) {
  const std::vector<Problem> problems = check(cfg);
  if (!problems.empty()) throw_problems(cfg, problems, nullptr);
}

std::string to_yaml(const Config& cfg) {
  std::string out = "# defom configuration, fully resolved (every key of every section)\n";
  std::string section;
  for (const Field& f : fields()) {
    if (section != f.section) {
      section = f.section;
      out += section + ":\n";
    }
    if (std::holds_alternative<CustomMap& (*)(Config&)>(f.get)) {
      const CustomMap& m = std::get<CustomMap& (*)(Config&)>(f.get)(const_cast<Config&>(cfg));
      if (m.empty()) {
        out += std::string("  ") + f.name + ": {}\n";
        continue;
      }
      out += std::string("  ") + f.name + ":\n";
      for (const auto& [name, entry] : m) {
        out += "    " + format_string(name) + ":\n";  // names are plain (valid_custom_name)
        for (const CustomField& cf : custom_fields())
          out += std::string("      ") + cf.name + ": " + format_custom_value(entry, cf) + "\n";
      }
      continue;
    }
    const bool is_map = std::holds_alternative<StringMap& (*)(Config&)>(f.get);
    if (is_map) {
      const StringMap& m = std::get<StringMap& (*)(Config&)>(f.get)(const_cast<Config&>(cfg));
      if (m.empty()) {
        out += std::string("  ") + f.name + ": {}\n";
      } else {
        out += std::string("  ") + f.name + ":\n";
        for (const auto& [k, v] : m) {
          // YAML limits implicit keys to 1024 characters; longer ones need the explicit form
          // (found by fuzz/fuzz_config: the printed config did not load back).
          const std::string key = format_string(k);
          if (key.size() > 1000) {
            out += "    ? " + key + "\n    : " + format_string(v) + "\n";
          } else {
            out += "    " + key + ": " + format_string(v) + "\n";
          }
        }
      }
      continue;
    }
    out += std::string("  ") + f.name + ": " + format_value(cfg, f) + "\n";
  }
  return out;
}

void save_config(const Config& cfg, const std::string& path) {
  try {
    util::write_file_atomic(path, to_yaml(cfg));
  } catch (const std::exception& e) {
    fail(std::string("save_config: ") + e.what());  // the message names the path
  }
}

std::string dataset_root(const DataConfig& data, const std::string& name,
                         const std::string& default_dir) {
  auto it = data.roots.find(name);
  if (it != data.roots.end() && !it->second.empty()) return it->second;
  std::string root = data.datasets_root;
  if (default_dir.empty()) return root;
  if (!root.empty() && root.back() == '/') return root + default_dir;
  return root + "/" + default_dir;
}

}  // namespace defom
