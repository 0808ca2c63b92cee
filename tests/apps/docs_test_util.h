// What the docs tests read out of README.md and docs/*.md: the commands of their fenced blocks
// (split into words as a shell would), and markdown tables.
#pragma once

#include <algorithm>
#include <cctype>
#include <filesystem>
#include <sstream>
#include <string>
#include <vector>

#include "test_util.h"

namespace defom::testing {

// README.md and docs/*.md of the source tree, README first, then by name.
inline std::vector<std::string> markdown_files() {
  const std::filesystem::path root(DEFOM_SOURCE_DIR);
  std::vector<std::string> files;
  for (const auto& e : std::filesystem::directory_iterator(root / "docs"))
    if (e.path().extension() == ".md") files.push_back(e.path().string());
  std::sort(files.begin(), files.end());
  files.insert(files.begin(), (root / "README.md").string());
  return files;
}

// The source-relative name of a file of the tree ("docs/training.md").
inline std::string source_relative(const std::string& path) {
  return std::filesystem::relative(path, DEFOM_SOURCE_DIR).string();
}

// `line` split into words as POSIX sh does for a simple command: blanks separate words, '...'
// and "..." quote (backslash escapes inside "..." and outside quotes), a word starting with '#'
// starts a comment. Sets *error for an unterminated quote.
inline std::vector<std::string> shell_words(const std::string& line, std::string* error) {
  std::vector<std::string> words;
  std::string w;
  bool in_word = false;
  for (size_t i = 0; i < line.size(); ++i) {
    const char c = line[i];
    if (std::isspace(static_cast<unsigned char>(c))) {
      if (in_word) words.push_back(w);
      w.clear();
      in_word = false;
    } else if (c == '#' && !in_word) {
      break;
    } else if (c == '\'' || c == '"') {
      // The closing quote: the next one, or for "..." the next one not escaped by a backslash.
      size_t end = i + 1;
      while (end < line.size() && line[end] != c) end += (c == '"' && line[end] == '\\') ? 2 : 1;
      if (end >= line.size()) {
        if (error) *error = "unterminated quote";
        return words;
      }
      for (size_t k = i + 1; k < end; ++k) {
        if (c == '"' && line[k] == '\\' && k + 1 < end) ++k;
        w += line[k];
      }
      i = end;
      in_word = true;
    } else if (c == '\\' && i + 1 < line.size()) {
      w += line[++i];
      in_word = true;
    } else {
      w += c;
      in_word = true;
    }
  }
  if (in_word) words.push_back(w);
  return words;
}

// One command of a fenced code block: where it is, as written, and its words without the
// leading NAME=value environment assignments (kept in `env`).
struct DocCommand {
  std::string where;  // "docs/training.md:242"
  std::string text;
  std::vector<std::string> env, words;
};

// Every command in the fenced blocks of `file` (lines joined at a trailing backslash; blank
// lines, comments and `export` lines are not commands).
inline std::vector<DocCommand> fenced_commands(const std::string& file, std::string* error) {
  std::vector<DocCommand> out;
  std::istringstream in(slurp(file));
  bool fenced = false;
  std::string pending;
  int line_no = 0, start = 0;
  for (std::string line; std::getline(in, line);) {
    ++line_no;
    const size_t first = line.find_first_not_of(" \t");
    const std::string body = first == std::string::npos ? "" : line.substr(first);
    if (body.rfind("```", 0) == 0) {
      fenced = !fenced;
      continue;
    }
    if (!fenced) continue;
    if (pending.empty()) start = line_no;
    if (!body.empty() && body.back() == '\\') {
      pending += body.substr(0, body.size() - 1) + " ";
      continue;
    }
    const std::string text = pending + body;
    pending.clear();
    std::string err;
    DocCommand c;
    c.where = source_relative(file) + ":" + std::to_string(start);
    c.text = text;
    std::vector<std::string> words = shell_words(text, &err);
    if (!err.empty() && error) *error += c.where + ": " + err + "\n";
    size_t k = 0;
    auto is_assignment = [](const std::string& w) {
      const size_t eq = w.find('=');
      if (eq == 0 || eq == std::string::npos) return false;
      return std::all_of(w.begin(), w.begin() + static_cast<long>(eq), [](char ch) {
        return std::isalnum(static_cast<unsigned char>(ch)) || ch == '_';
      });
    };
    while (k < words.size() && is_assignment(words[k])) c.env.push_back(words[k++]);
    c.words.assign(words.begin() + static_cast<long>(k), words.end());
    if (c.words.empty() || c.words[0] == "export") continue;
    out.push_back(c);
  }
  if (fenced && error) *error += source_relative(file) + ": a code block is not closed\n";
  return out;
}

// The cells of a markdown table row ("| a | b |" -> {"a", "b"}).
inline std::vector<std::string> table_cells(const std::string& row) {
  std::vector<std::string> cells;
  std::string s = row;
  const size_t a = s.find('|'), b = s.rfind('|');
  if (a == std::string::npos || a == b) return cells;
  s = s.substr(a + 1, b - a - 1);
  std::istringstream in(s);
  for (std::string cell; std::getline(in, cell, '|');) {
    const size_t f = cell.find_first_not_of(' '), l = cell.find_last_not_of(' ');
    cells.push_back(f == std::string::npos ? "" : cell.substr(f, l - f + 1));
  }
  return cells;
}

// The rows (header, separator, body) of the first table in `text` whose header row starts with
// `header_start`; empty when there is none.
inline std::vector<std::string> table_starting_with(const std::string& text,
                                                    const std::string& header_start) {
  std::vector<std::string> rows;
  std::istringstream in(text);
  bool inside = false;
  for (std::string line; std::getline(in, line);) {
    if (!inside && line.rfind(header_start, 0) == 0) inside = true;
    if (!inside) continue;
    if (line.empty() || line[0] != '|') break;
    rows.push_back(line);
  }
  return rows;
}

}  // namespace defom::testing
