// Tests of the key reference (config_keys_markdown, --print-keys): every key of the one key table
// has a description, and the table has one row per key, in to_yaml order, with the default as
// to_yaml prints it.
#include <gtest/gtest.h>

#include <CLI/CLI.hpp>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include "io/config.h"
#include "io/config_cli.h"
#include "io/config_schema.h"
#include "io/config_test_util.h"

using defom::Config;
using defom::config_detail::custom_fields;
using defom::config_detail::CustomField;
using defom::config_detail::Field;
using defom::config_detail::fields;

namespace {

std::vector<std::string> lines_of(const std::string& text) {
  std::vector<std::string> lines;
  std::istringstream in(text);
  for (std::string line; std::getline(in, line);) lines.push_back(line);
  return lines;
}

std::string trim(const std::string& s) {
  const size_t b = s.find_first_not_of(' ');
  if (b == std::string::npos) return std::string();
  return s.substr(b, s.find_last_not_of(' ') - b + 1);
}

// The cells of one markdown table row "| a | b | c |", split at unescaped '|', unescaped.
std::vector<std::string> cells_of(const std::string& row) {
  std::vector<std::string> cells;
  std::string cell;
  bool started = false;
  for (size_t i = 0; i < row.size(); ++i) {
    if (row[i] == '\\' && i + 1 < row.size() && row[i + 1] == '|') {
      cell += '|';
      ++i;
    } else if (row[i] == '|') {
      if (started) cells.push_back(trim(cell));
      cell.clear();
      started = true;
    } else {
      cell += row[i];
    }
  }
  if (!trim(cell).empty()) cells.push_back(trim(cell));  // no closing '|': kept to fail the test
  return cells;
}

// section.key -> value of the one-line entries of to_yaml's output ("  key: value").
std::map<std::string, std::string> yaml_values(const std::string& yaml) {
  std::map<std::string, std::string> values;
  std::string section;
  for (const std::string& line : lines_of(yaml)) {
    if (line.empty() || line[0] == '#') continue;
    if (line[0] != ' ') {
      section = line.substr(0, line.find(':'));
      continue;
    }
    if (line.rfind("  ", 0) != 0 || line[2] == ' ') continue;  // entries of a map
    const size_t colon = line.find(": ");
    if (colon == std::string::npos) continue;
    values[section + "." + line.substr(2, colon - 2)] = line.substr(colon + 2);
  }
  return values;
}

void expect_one_line_doc(const char* doc, const std::string& key) {
  ASSERT_NE(doc, nullptr) << key;
  const std::string d = doc;
  EXPECT_FALSE(d.empty()) << key << " has no description";
  if (d.empty()) return;
  EXPECT_EQ(d.find('\n'), std::string::npos) << key << ": " << d;
  EXPECT_NE(d.back(), '.') << key << ": descriptions end without a period: " << d;
  EXPECT_EQ(d, trim(d)) << key << ": no leading or trailing spaces";
}

}  // namespace

TEST(ConfigKeys, EveryKeyHasADescription) {
  for (const Field& f : fields()) expect_one_line_doc(f.doc, f.key());
  for (const CustomField& f : custom_fields())
    expect_one_line_doc(f.doc, std::string("data.custom.<name>.") + f.name);
}

TEST(ConfigKeys, MarkdownHasOneRowPerKeyInOrder) {
  const std::string md = defom::config_keys_markdown();
  ASSERT_FALSE(md.empty());
  EXPECT_EQ(md.back(), '\n');
  const std::vector<std::string> lines = lines_of(md);
  ASSERT_EQ(lines.size(), 2 + fields().size() + custom_fields().size()) << md;
  EXPECT_EQ(lines[0], "| key | default | what it does |");
  EXPECT_EQ(lines[1], "|---|---|---|");

  size_t row = 2;
  for (const Field& f : fields()) {
    const std::vector<std::string> cells = cells_of(lines[row++]);
    ASSERT_EQ(cells.size(), 3u) << lines[row - 1];
    EXPECT_EQ(cells[0], "`" + f.key() + "`");
    EXPECT_EQ(cells[2], f.doc);
  }
  for (const CustomField& f : custom_fields()) {
    const std::vector<std::string> cells = cells_of(lines[row++]);
    ASSERT_EQ(cells.size(), 3u) << lines[row - 1];
    EXPECT_EQ(cells[0], std::string("`data.custom.<name>.") + f.name + "`");
    EXPECT_EQ(cells[2], f.doc);
  }
}

TEST(ConfigKeys, DefaultsAreWhatToYamlPrints) {
  const std::string md = defom::config_keys_markdown();
  std::map<std::string, std::string> defaults;  // key cell (without backticks) -> default cell
  for (const std::string& line : lines_of(md)) {
    const std::vector<std::string> cells = cells_of(line);
    if (cells.size() == 3 && cells[0].size() > 2 && cells[0].front() == '`')
      defaults[cells[0].substr(1, cells[0].size() - 2)] = cells[1];
  }
  EXPECT_EQ(defaults["model.dinov2_encoder"], "vits");
  EXPECT_EQ(defaults["model.hidden_dims"], "[128, 128, 128]");
  EXPECT_EQ(defaults["train.do_flip"], "\"\"");
  EXPECT_EQ(defaults["data.roots"], "{}");
  EXPECT_EQ(defaults["data.custom"], "{}");
  EXPECT_EQ(defaults["data.custom.<name>.disparity"], "pfm");
  EXPECT_EQ(defaults["data.custom.<name>.bad_thresholds"], "[]");

  // Every key's default cell is the value to_yaml prints for a default configuration.
  const std::map<std::string, std::string> printed = yaml_values(defom::to_yaml(Config{}));
  ASSERT_EQ(printed.count("train.lr"), 1u);
  EXPECT_EQ(defaults["train.lr"], printed.at("train.lr"));
  for (const Field& f : fields()) {
    ASSERT_EQ(printed.count(f.key()), 1u) << f.key();
    EXPECT_EQ(defaults[f.key()], printed.at(f.key())) << f.key();
  }
}

TEST(ConfigKeys, PipesInCellsAreEscaped) {
  // Each row has exactly the four column separators: a '|' in a value or a description is '\|'.
  for (const std::string& line : lines_of(defom::config_keys_markdown())) {
    int separators = 0;
    for (size_t i = 0; i < line.size(); ++i)
      if (line[i] == '|' && (i == 0 || line[i - 1] != '\\')) ++separators;
    EXPECT_EQ(separators, 4) << line;
  }
}

TEST(ConfigKeys, PrintKeysFlag) {
  {
    CLI::App app("test");
    defom::ConfigOptions opts;
    defom::add_config_options(app, opts);
    const char* argv[] = {"test", "--print-keys", "--set", "train.name=ignored"};
    app.parse(4, argv);
    EXPECT_TRUE(opts.print_keys);
    EXPECT_FALSE(opts.print_config);
    const Config c = defom::resolve_config(opts);
    std::ostringstream out;
    EXPECT_TRUE(defom::maybe_print_config(opts, c, out));
    // The defaults, whatever the configuration: the same text from every binary.
    EXPECT_EQ(out.str(), defom::config_keys_markdown());
    EXPECT_CONTAINS(app.help(), "--print-keys");
  }
  {
    CLI::App app("test");
    defom::ConfigOptions opts;
    defom::add_config_options(app, opts);
    const char* argv[] = {"test", "--print-keys", "--print-config"};
    app.parse(3, argv);
    const Config c = defom::resolve_config(opts);
    std::ostringstream out;
    EXPECT_TRUE(defom::maybe_print_config(opts, c, out));
    EXPECT_EQ(out.str(), defom::config_keys_markdown() + defom::to_yaml(c));
  }
  {
    CLI::App app("test");
    defom::ConfigOptions opts;
    defom::add_config_options(app, opts);
    const char* argv[] = {"test"};
    app.parse(1, argv);
    EXPECT_FALSE(opts.print_keys);
    std::ostringstream out;
    EXPECT_FALSE(defom::maybe_print_config(opts, defom::resolve_config(opts), out));
    EXPECT_TRUE(out.str().empty());
  }
}
