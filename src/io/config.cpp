// Configuration: defaults -> YAML files (with `include:`) -> `a.b=c` overrides -> validate.
// This file reads YAML and `--set` assignments onto a Config; the one table of keys (fields())
// is io/config_keys.cpp, equality and printing are in io/config_schema.cpp, the checks in
// io/config_validate.cpp.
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

#include "io/config_schema.h"
#include "util/strings.h"

namespace defom {
using namespace config_detail;

namespace {

namespace fs = std::filesystem;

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

}  // namespace

namespace config_detail {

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

}  // namespace config_detail

namespace {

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

// An enumerated key: one of its words (EnumWords), read here once; the rest of the code sees
// the enum.
template <class E>
E parse_enum(const YAML::Node& n, const Ctx& ctx) {
  E out{};
  if (is_plain_scalar(n) && parse_enum_word(n.Scalar(), out)) return out;
  if (!n.IsScalar()) type_error(ctx, EnumWords<E>::expected(), n);
  std::vector<std::string> words;
  for (const auto& [value, w] : EnumWords<E>::words()) words.push_back(w);
  fail(where(ctx.src, ctx.mark) + ": '" + ctx.key + "' must be " + EnumWords<E>::expected() +
       ", got '" + n.Scalar() + "'" + did_you_mean(n.Scalar(), words));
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
        } else if constexpr (std::is_same_v<T, std::vector<double>>) {
          target =
              parse_list<double>(value, ctx, "a list of numbers (e.g. [1, 3, 5])", parse_double);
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
        } else if constexpr (std::is_enum_v<T>) {
          target = parse_enum<T>(value, ctx);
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
         ": expected a mapping with the sections model, train, eval, data, camera (and optionally "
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
           did_you_mean(name, top) + "; the sections are model, train, eval, data, camera");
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

void apply_override_impl(Config& cfg, const ConfigOverride& override_,
                         std::map<std::string, std::string>* provenance) {
  const std::string& assignment = override_.assignment;
  const std::string shown = override_.flag.empty() ? "override '" + assignment + "'"
                                                   : override_.flag + " (" + assignment + ")";
  const size_t eq = assignment.find('=');
  if (eq == std::string::npos)
    fail(shown + ": expected KEY=VALUE (e.g. train.lr=1e-4 or model.hidden_dims=[128,128,128])");
  const std::string key = util::trim(assignment.substr(0, eq));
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

}  // namespace

// ---------------------------------------------------------------------------------------------
// Public API

Config load_config(const std::vector<std::string>& files,
                   const std::vector<ConfigOverride>& overrides) {
  Config cfg;
  std::map<std::string, std::string> provenance;
  for (const std::string& file : files) {
    std::vector<fs::path> stack;
    apply_file(cfg, file, file, nullptr, YAML::Mark::null_mark(), stack, &provenance);
  }
  for (const ConfigOverride& o : overrides) apply_override_impl(cfg, o, &provenance);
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

void apply_override(Config& cfg, const ConfigOverride& override_) {
  Config updated = cfg;  // all or nothing: cfg is unchanged when this throws
  apply_override_impl(updated, override_, nullptr);
  cfg = std::move(updated);
}

}  // namespace defom
