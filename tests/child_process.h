#pragma once
// The tests' separate processes: the same ChildProcess as `ngpmpc demo` uses.

#include "ngpmpc/common/child_process.h"

namespace ngpmpc::test {
using ChildProcess = ::ngpmpc::ChildProcess;
}  // namespace ngpmpc::test
