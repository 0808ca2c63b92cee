// Internal to the configuration (io/config.cpp, io/config_keys.cpp, io/config_schema.cpp,
// io/config_validate.cpp): the one table of keys that parsing, printing, equality and
// suggestions walk, and what the YAML loader and the validator share. Torch- and YAML-free.
#pragma once

#include <map>
#include <string>
#include <utility>
#include <variant>
#include <vector>

#include "io/config.h"

namespace defom::config_detail {

using StringMap = std::map<std::string, std::string>;
using CustomMap = std::map<std::string, CustomDatasetConfig>;
using Accessor =
    std::variant<std::string& (*)(Config&), int& (*)(Config&), double& (*)(Config&),
                 bool& (*)(Config&), std::vector<int>& (*)(Config&),
                 std::vector<double>& (*)(Config&), std::vector<std::string>& (*)(Config&),
                 StringMap& (*)(Config&), CustomMap& (*)(Config&), Precision& (*)(Config&),
                 BnMode& (*)(Config&), MemoryFormat& (*)(Config&), MiddleburyRes& (*)(Config&),
                 OnError& (*)(Config&), WinogradMode& (*)(Config&)>;

// The words of an enumerated key (io/config_keys.cpp): each value's first word is the one
// printed, later words of the same value are accepted spellings (eval.middlebury_res: half = H);
// `expected` is what an error says the key must be.
template <class E>
struct EnumWords {
  static const std::vector<std::pair<E, const char*>>& words();
  static const char* expected();
};
// The specializations io/config_keys.cpp defines, declared for every file that uses them.
#define DEFOM_DECLARE_ENUM_WORDS(E)                                    \
  template <>                                                          \
  const std::vector<std::pair<E, const char*>>& EnumWords<E>::words(); \
  template <>                                                          \
  const char* EnumWords<E>::expected();
DEFOM_DECLARE_ENUM_WORDS(Precision)
DEFOM_DECLARE_ENUM_WORDS(BnMode)
DEFOM_DECLARE_ENUM_WORDS(MemoryFormat)
DEFOM_DECLARE_ENUM_WORDS(MiddleburyRes)
DEFOM_DECLARE_ENUM_WORDS(OnError)
DEFOM_DECLARE_ENUM_WORDS(WinogradMode)
#undef DEFOM_DECLARE_ENUM_WORDS

// The word of `value` (its first one).
template <class E>
std::string enum_word(E value) {
  for (const auto& [v, w] : EnumWords<E>::words())
    if (v == value) return w;
  return "?";
}
// The value `word` names, or false.
template <class E>
bool parse_enum_word(const std::string& word, E& out) {
  for (const auto& [value, w] : EnumWords<E>::words())
    if (word == w) return out = value, true;
  return false;
}

struct Field {
  const char* section;
  const char* name;
  Accessor get;
  const char* doc;  // one line: what the key does and its allowed values (no trailing period)
  std::string key() const { return std::string(section) + "." + name; }
};

// Every key of every section, in to_yaml order (io/config_keys.cpp).
const std::vector<Field>& fields();

// The keys of one data.custom.<name> entry, in printing order.
using CustomMember =
    std::variant<std::string CustomDatasetConfig::*, bool CustomDatasetConfig::*,
                 double CustomDatasetConfig::*, std::vector<double> CustomDatasetConfig::*>;
struct CustomField {
  const char* name;
  CustomMember member;
  const char* doc;  // as Field::doc
};

const std::vector<CustomField>& custom_fields();
const CustomField* find_custom_field(const std::string& name);
std::vector<std::string> custom_field_names();
// Custom dataset names become part of keys (data.custom.<name>.<key>) and of dataset names
// (custom:<name>): letters, digits, '_' and '-' only.
bool valid_custom_name(const std::string& name);
const std::vector<std::string>& section_names();
const Field* find_field(const std::string& section, const std::string& name);

// " (did you mean '<nearest candidate>'?)", or "" when nothing is near.
std::string did_you_mean(const std::string& word, const std::vector<std::string>& candidates);
// Candidate full keys for an unknown key: every field, as section.name.
std::vector<std::string> key_candidates();
// What an unknown-key error appends: the key that replaced it, or a suggestion.
std::string unknown_key_hint(const std::string& key);

[[noreturn]] inline void fail(const std::string& message) { throw ConfigError(message); }

// Strict number parsing (io/config.cpp); the printer checks its output reads back with it.
bool parse_double_text(const std::string& s, double& out);

// Values as YAML text (io/config_schema.cpp).
std::string format_string(const std::string& s);
std::string format_custom_value(const CustomDatasetConfig& entry, const CustomField& f);
std::string format_value(const Config& cfg, const Field& field);

// Validation (io/config_validate.cpp): every problem of cfg, and the ConfigError listing them
// with each key's value and, when known, where it was set.
struct Problem {
  std::string key;
  std::string message;
};
std::vector<Problem> check(const Config& cfg);
[[noreturn]] void throw_problems(const Config& cfg, const std::vector<Problem>& problems,
                                 const std::map<std::string, std::string>* provenance);

}  // namespace defom::config_detail
