#include "ngpmpc/server/durable_file.h"

#include <fcntl.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <cstdlib>
#include <cstring>
#include <fstream>

#include "ngpmpc/server/frame_validation.h"

namespace ngpmpc::server {

namespace fs = std::filesystem;

namespace {

[[noreturn]] void internal(const std::string& what) { throw ServiceError(Code::kInternal, what); }

// A failed write or sync: RESOURCE_EXHAUSTED when the disk or the quota is full (the client may
// retry once space is freed), INTERNAL otherwise.
[[noreturn]] void storageFailure(const std::string& what, int err) {
  const std::string message = what + ": " + std::strerror(err);
  if (err == ENOSPC || err == EDQUOT)
    throw ServiceError(Code::kResourceExhausted, message + " (the data directory's disk is full)");
  internal(message);
}

std::atomic<uint64_t> g_temp_counter{0};

}  // namespace

void writeAll(int fd, std::string_view bytes, const fs::path& path) {
  size_t at = 0;
  while (at < bytes.size()) {
    const ssize_t n = ::write(fd, bytes.data() + at, bytes.size() - at);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) storageFailure("store: write " + path.string(), n < 0 ? errno : ENOSPC);
    at += size_t(n);
  }
}

std::string readAll(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) internal("store: cannot read " + path.string());
  return std::string(std::istreambuf_iterator<char>(in), {});
}

void syncDirectory(const fs::path& dir) {
  const int fd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (fd < 0) internal("store: open " + dir.string() + ": " + std::strerror(errno));
  const int rc = ::fsync(fd);
  const int err = errno;
  ::close(fd);
  if (rc != 0) storageFailure("store: fsync " + dir.string(), err);
}

void writeFileDurably(const fs::path& path, std::string_view bytes) {
  const fs::path temp =
      path.parent_path() / (".tmp-" + std::to_string(::getpid()) + "-" +
                            std::to_string(g_temp_counter++) + "-" + path.filename().string());
  const int fd = ::open(temp.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (fd < 0) storageFailure("store: create " + temp.string(), errno);
  try {
    writeAll(fd, bytes, temp);
#ifdef NGPMPC_FAULT_INJECTION
    static const bool skip_fsync = std::getenv("NGPMPC_FAULT_SKIP_FILE_FSYNC") != nullptr;
    if (!skip_fsync)
#endif
      if (::fsync(fd) != 0) storageFailure("store: fsync " + temp.string(), errno);
  } catch (...) {
    ::close(fd);
    ::unlink(temp.c_str());
    throw;
  }
  ::close(fd);
  if (::rename(temp.c_str(), path.c_str()) != 0) {
    const int err = errno;
    ::unlink(temp.c_str());
    internal("store: rename to " + path.string() + ": " + std::strerror(err));
  }
  syncDirectory(path.parent_path());
}

}  // namespace ngpmpc::server
