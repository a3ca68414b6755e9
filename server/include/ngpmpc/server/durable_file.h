#pragma once
// Files that survive a crash or a power cut: written under a temporary name, synced, renamed
// into place, and their directory synced. Failures throw ServiceError(kInternal) naming the
// path and the system's reason.

#include <filesystem>
#include <string>
#include <string_view>

namespace ngpmpc::server {

/// Writes a whole file durably: temporary name, fsync, rename, fsync of the directory.
void writeFileDurably(const std::filesystem::path& path, std::string_view bytes);

/// fsync of a directory (after a rename or create inside it).
void syncDirectory(const std::filesystem::path& dir);

/// Writes all of `bytes` to `fd` (retrying short writes and EINTR); `path` names it in errors.
void writeAll(int fd, std::string_view bytes, const std::filesystem::path& path);

/// The whole file.
std::string readAll(const std::filesystem::path& path);

}  // namespace ngpmpc::server
