// The documented commands work as written: every command in a fenced block of README.md and
// docs/*.md that starts with build/defom_ or scripts/ (after NAME=value assignments), and every
// example that a binary's --help ends with.
// - build/defom_<x>: the binary exists; each configs/ path it names exists; and it parses the
//   command line, its --config files and --set keys and exits 0 when run with its parse-only
//   flag appended (--print-config, or --dry-run for defom_synth, which takes no config). A
//   renamed flag or key, a removed config or a broken option exclusion then fails here.
// - scripts/<x>: the script exists and is executable; each configs/ path it names exists.
// The commands run in an empty folder whose configs/, docs/ and scripts/ link to the source
// tree's, so nothing they might write lands in the tree.
#include <gtest/gtest.h>
#include <sys/stat.h>
#include <unistd.h>

#include <filesystem>
#include <map>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include "apps/apps_test_util.h"
#include "apps/docs_test_util.h"

using namespace defom::testing;
namespace fs = std::filesystem;

namespace {

const std::vector<std::string> kBinaries = {"defom_train", "defom_eval",  "defom_infer",
                                            "defom_bench", "defom_synth", "defom_demo",
                                            "defom_sweep"};

// The flag that makes a binary parse everything, print and exit without doing any work.
std::string parse_only_flag(const std::string& binary) {
  return binary == "defom_synth" ? "--dry-run" : "--print-config";
}

// An empty folder with configs/, docs/ and scripts/ linked to the source tree's.
const TempDir& sandbox() {
  static const std::unique_ptr<TempDir> dir = [] {
    auto d = std::make_unique<TempDir>("docs_commands");
    for (const char* sub : {"configs", "docs", "scripts"})
      fs::create_directory_symlink(fs::path(DEFOM_SOURCE_DIR) / sub, d->file(sub));
    return d;
  }();
  return *dir;
}

// The configs/ paths a command names (as words or as the value of key=value), missing from the
// source tree.
std::vector<std::string> missing_configs(const std::vector<std::string>& words) {
  std::vector<std::string> missing;
  for (const auto& w : words) {
    const size_t at = w.find("configs/");
    if (at != 0 && (at == std::string::npos || w[at - 1] != '=')) continue;
    const std::string path = w.substr(at);
    if (!fs::exists(fs::path(DEFOM_SOURCE_DIR) / path)) missing.push_back(path);
  }
  return missing;
}

// A command to run with its parse-only flag (binary name and arguments).
struct ParseRun {
  std::string where, text, binary;
  std::vector<std::string> args;
};

// Checks what can be checked without running `c` (into `problems`), and returns the parse-only
// run of a binary command (binary "" for a script or a command of neither kind).
ParseRun check_statically(const DocCommand& c, std::vector<std::string>* problems) {
  ParseRun run{c.where, c.text, "", {}};
  const std::string& first = c.words[0];
  auto problem = [&](const std::string& what) {
    problems->push_back(c.where + ": " + what + "\n    " + c.text);
  };
  for (const auto& m : missing_configs(c.words)) problem("no such file " + m);
  if (first.rfind("scripts/", 0) == 0) {
    const fs::path script = fs::path(DEFOM_SOURCE_DIR) / first;
    if (!fs::is_regular_file(script))
      problem("no such script " + first);
    else if (::access(script.c_str(), X_OK) != 0)
      problem(first + " is not executable");
    return run;
  }
  if (first.rfind("build/defom_", 0) != 0) return run;
  const std::string binary = first.substr(6);
  if (std::find(kBinaries.begin(), kBinaries.end(), binary) == kBinaries.end()) {
    problem("no binary " + binary);
    return run;
  }
  run.binary = binary;
  run.args.assign(c.words.begin() + 1, c.words.end());
  const std::string flag = parse_only_flag(binary);
  if (std::find(run.args.begin(), run.args.end(), flag) == run.args.end()) run.args.push_back(flag);
  return run;
}

// Runs the parse-only runs (two at a time) and adds a problem for each that did not exit 0.
void check_parse_runs(const std::vector<ParseRun>& runs, std::vector<std::string>* problems) {
  std::vector<Invocation> inv;
  for (const auto& r : runs) inv.push_back({r.binary, r.args, sandbox().str()});
  const auto results = run_binaries(inv);
  for (size_t i = 0; i < runs.size(); ++i)
    if (results[i].exit_code != 0)
      problems->push_back(runs[i].where + ": does not parse with " +
                          parse_only_flag(runs[i].binary) + "\n    " + runs[i].text + "\n" +
                          results[i].describe());
}

std::string joined(const std::vector<std::string>& problems) {
  std::ostringstream s;
  for (const auto& p : problems) s << p << "\n";
  return s.str();
}

}  // namespace

TEST(DocsCommands, EveryDocumentedCommandParses) {
  std::vector<std::string> problems;
  std::vector<ParseRun> runs;
  std::map<std::string, int> per_kind;
  for (const auto& file : markdown_files()) {
    std::string error;
    for (const DocCommand& c : fenced_commands(file, &error)) {
      const ParseRun run = check_statically(c, &problems);
      const std::string& first = c.words[0];
      if (!run.binary.empty()) {
        runs.push_back(run);
        ++per_kind[run.binary];
      } else if (first.rfind("scripts/", 0) == 0) {
        ++per_kind["scripts"];
      }
    }
    if (!error.empty()) problems.push_back(error);
  }
  check_parse_runs(runs, &problems);
  std::cerr << runs.size() << " binary commands, " << per_kind["scripts"]
            << " script commands checked\n";
  EXPECT_TRUE(problems.empty()) << problems.size() << " documented commands fail:\n"
                                << joined(problems);
  // The extraction itself works: the two commands of the README's first screen are found, and
  // every binary is documented by at least one command.
  EXPECT_GE(per_kind["scripts"], 2);
  for (const auto& b : kBinaries) EXPECT_GE(per_kind[b], 1) << b << " has no documented command";
}

TEST(DocsCommands, EveryHelpEndsWithExamplesThatParse) {
  std::vector<Invocation> helps;
  for (const auto& b : kBinaries) helps.push_back({b, {"--help"}});
  const auto results = run_binaries(helps);
  std::vector<std::string> problems;
  std::vector<ParseRun> runs;
  for (size_t i = 0; i < kBinaries.size(); ++i) {
    const ProcResult& r = results[i];
    ASSERT_EQ(r.exit_code, 0) << r.describe();
    const size_t at = r.out.rfind("\nExamples:\n");
    if (at == std::string::npos) {
      problems.push_back(kBinaries[i] + " --help does not end with Examples:\n" + r.out);
      continue;
    }
    // Everything after "Examples:" is examples, one per line.
    std::istringstream in(r.out.substr(at + 11));
    int n = 0;
    for (std::string line; std::getline(in, line);) {
      if (line.find_first_not_of(' ') == std::string::npos) continue;
      DocCommand c;
      c.where = kBinaries[i] + " --help, example " + std::to_string(++n);
      c.text = line;
      c.words = shell_words(line, nullptr);
      if (c.words.empty() || c.words[0] != kBinaries[i] || line.rfind("  ", 0) != 0) {
        problems.push_back(c.where + ": not an indented " + kBinaries[i] + " command: " + line);
        continue;
      }
      c.words[0] = "build/" + c.words[0];
      const ParseRun run = check_statically(c, &problems);
      if (!run.binary.empty()) runs.push_back(run);
    }
    if (n < 1 || n > 2)
      problems.push_back(kBinaries[i] + " --help: " + std::to_string(n) + " examples (one or two)");
  }
  check_parse_runs(runs, &problems);
  EXPECT_TRUE(problems.empty()) << joined(problems);
}

// The reader itself: quoting, comments, continuations and assignments as a shell reads them.
TEST(DocsCommands, CommandsAreSplitAsAShellDoes) {
  std::string error;
  EXPECT_EQ(shell_words("a 'b c' \"d \\\"e\\\"\" f\\ g  # h", &error),
            (std::vector<std::string>{"a", "b c", "d \"e\"", "f g"}));
  EXPECT_EQ(error, "");
  shell_words("a 'b", &error);
  EXPECT_EQ(error, "unterminated quote");
  TempDir t("docs_reader");
  const std::string md = t.write("x.md",
                                 "text build/defom_eval --not-a-command\n"
                                 "  ```\n"
                                 "  # a comment\n"
                                 "  export A=1\n"
                                 "  A=1 B=x scripts/one.sh --flag \\\n"
                                 "    configs/y.yaml  # trailing\n"
                                 "  ```\n"
                                 "```\nbuild/defom_train --config 'configs/a b.yaml'\n```\n");
  const auto cmds = fenced_commands(md, &error);
  ASSERT_EQ(cmds.size(), 2u);
  EXPECT_EQ(cmds[0].env, (std::vector<std::string>{"A=1", "B=x"}));
  EXPECT_EQ(cmds[0].words,
            (std::vector<std::string>{"scripts/one.sh", "--flag", "configs/y.yaml"}));
  EXPECT_TRUE(Contains(cmds[0].where, "x.md:5")) << cmds[0].where;
  EXPECT_EQ(cmds[1].words,
            (std::vector<std::string>{"build/defom_train", "--config", "configs/a b.yaml"}));
  EXPECT_EQ(missing_configs(cmds[1].words), (std::vector<std::string>{"configs/a b.yaml"}));
  EXPECT_EQ(
      missing_configs({"--set", "x=configs/quickstart.yaml", "--config", "configs/nope.yaml"}),
      (std::vector<std::string>{"configs/nope.yaml"}));
}

// docs/configuration.md's key table is what the key table in the code prints: regenerate the
// part between the two comment lines with `build/defom_train --print-keys` when this fails.
TEST(DocsCommands, TheKeyReferenceIsTheGeneratedTable) {
  const std::string doc = slurp(std::string(DEFOM_SOURCE_DIR) + "/docs/configuration.md");
  const std::string begin = "<!-- generated by build/defom_train --print-keys: do not edit -->\n";
  const std::string end = "<!-- end of generated table -->";
  const size_t a = doc.find(begin), b = doc.find(end);
  ASSERT_NE(a, std::string::npos) << "docs/configuration.md has no line " << begin;
  ASSERT_NE(b, std::string::npos) << "docs/configuration.md has no line " << end;
  ASSERT_LT(a, b);
  const std::string documented = doc.substr(a + begin.size(), b - a - begin.size());
  const auto runs =
      run_binaries({{"defom_train", {"--print-keys"}}, {"defom_eval", {"--print-keys"}}});
  for (const ProcResult& r : runs) {
    ASSERT_EQ(r.exit_code, 0) << r.describe();
    EXPECT_EQ(r.out, documented) << r.command
                                 << " differs from docs/configuration.md's table: regenerate it";
  }
  EXPECT_GT(documented.size(), 1000u);
}
