// What walks the configuration's table of keys (io/config_keys.cpp): lookups, the "did you
// mean" suggestions, the printing of values and of the whole configuration (to_yaml), the key
// reference (config_keys_markdown) and equality.
#include "io/config_schema.h"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdio>
#include <limits>
#include <locale>
#include <sstream>
#include <variant>

#include "io/config.h"
#include "util/atomic_file.h"

namespace defom {
namespace config_detail {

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
  static const std::vector<std::string> names = {"model", "train",  "eval",
                                                 "data",  "camera", "dist"};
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
  if (key == "train.dist_timeout_s") return " (train.dist_timeout_s was renamed dist.timeout_s)";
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
        } else if constexpr (std::is_same_v<T, std::vector<double>>) {
          return format_list(v, format_double);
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
        } else if constexpr (std::is_enum_v<T>) {
          return enum_word(v);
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

}  // namespace config_detail

using namespace config_detail;

std::vector<std::string> config_keys() { return key_candidates(); }

namespace {

// One markdown table cell: '|' escaped.
std::string markdown_cell(const std::string& text) {
  std::string out;
  for (const char ch : text) {
    if (ch == '|') out += '\\';
    out += ch;
  }
  return out;
}

std::string markdown_row(const std::string& key, const std::string& value, const char* doc) {
  return "| `" + markdown_cell(key) + "` | " + markdown_cell(value) + " | " + markdown_cell(doc) +
         " |\n";
}

}  // namespace

std::string config_keys_markdown() {
  const Config defaults;
  std::string out = "| key | default | what it does |\n|---|---|---|\n";
  for (const Field& f : fields()) out += markdown_row(f.key(), format_value(defaults, f), f.doc);
  const CustomDatasetConfig custom;
  for (const CustomField& f : custom_fields())
    out += markdown_row(std::string("data.custom.<name>.") + f.name, format_custom_value(custom, f),
                        f.doc);
  return out;
}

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
