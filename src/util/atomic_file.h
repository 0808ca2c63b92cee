// Atomic file writes: every file the project writes goes through here, so a reader (or a
// crashed/killed writer) never sees a half-written file under the final name.
//
// The data is written to a temporary file in the same directory as the target (so the final
// std::rename stays on one file system and is atomic on POSIX), then renamed over the target.
// The temporary name is `<stem>.tmp.<pid>.<seq><ext>` where <ext> is the target's extension
// (e.g. `out.png` -> `out.tmp.1234.0.png`), because writers such as cv::imwrite pick the
// codec from the extension; <seq> is a per-process counter so that two threads writing the
// same target never share a temporary file. Parent directories are created as needed.
// The temporary is fsync'ed before the rename and its directory after it, so that a power loss
// leaves either the old file or the complete new one under the final name, never a truncated
// one. On any failure the temporary file is removed and an exception is thrown; an existing
// file at the target path is left untouched. A writer killed mid-write (SIGKILL, OOM) leaves its
// temporary behind: remove_stale_temporaries() clears those at the next start.
#pragma once

#include <functional>
#include <string>
#include <vector>

namespace defom::util {

// Writes `bytes` to `path` atomically. Throws std::runtime_error naming `path` on failure.
void write_file_atomic(const std::string& path, const std::string& bytes);

// Calls `writer(tmp_path)`, which must create the file `tmp_path`, then renames it over `path`.
// If the writer throws, the temporary file is removed and the writer's exception is rethrown
// unchanged; if it returns without creating the file, or the rename fails, std::runtime_error
// naming `path` is thrown.
void write_file_atomic(const std::string& path,
                       const std::function<void(const std::string& tmp_path)>& writer);

// A fresh temporary name in the directory of `path`, as write_file_atomic uses (each call
// returns a new name; exposed for tests and tools).
std::string atomic_temp_path(const std::string& path);

// The process id in the name of a temporary of write_file_atomic (`<stem>.tmp.<pid>.<seq><ext>`,
// a file name without directories), or -1 when `file_name` is not one.
long temp_file_pid(const std::string& file_name);

// Whether process `pid` exists (it may belong to another user). False for pid <= 0.
bool process_alive(long pid);

// Removes the temporaries that killed writers left in directory `dir` (not recursive): files
// named as write_file_atomic names them whose process is no longer alive. Temporaries of this
// process or of any other live process (a concurrent writer) are kept. Returns the paths
// removed; a missing or unreadable directory removes nothing.
std::vector<std::string> remove_stale_temporaries(const std::string& dir);

}  // namespace defom::util
