// Transparent huge pages for the heap, which glibc's malloc asks the kernel for only when the
// GLIBC_TUNABLES environment variable says so at the process's start (glibc.malloc.hugetlb=1,
// glibc 2.35 on). With 4 KB pages every first touch of the activations costs a page fault, and
// on virtual machines a fault is slow (docs/performance.md). Torch-free.
#pragma once

#include <string>

namespace defom::util {

// Runs the program again (execv of /proc/self/exe, the same argv) with glibc.malloc.hugetlb=1
// added to GLIBC_TUNABLES, unless: the variable already sets glibc.malloc.hugetlb (either way),
// DEFOM_SYSTEM_MALLOC is set (the opt-out of every malloc setting), the kernel's transparent
// huge pages are off ("[never]" or unreadable), or the running executable's file name is not
// `program` (a caller inside another binary). Returns only when it does not run it again, or
// when execv fails (then the process goes on as it is).
void reexec_with_transparent_huge_pages(const std::string& program, char** argv);

// Whether DEFOM_SYSTEM_MALLOC is set: the opt-out of every malloc setting (these huge pages and
// models::configure_runtime's mallopt calls).
bool system_malloc_requested();

// Whether this process's heap asked for transparent huge pages (GLIBC_TUNABLES has
// glibc.malloc.hugetlb=1).
bool heap_uses_transparent_huge_pages();

}  // namespace defom::util
