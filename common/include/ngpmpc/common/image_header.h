#pragma once
// The pixel size of a PNG or JPEG file from its header, without decoding the image.

#include <filesystem>
#include <optional>

namespace ngpmpc {

struct ImageSize {
  int width = 0, height = 0;
  bool operator==(const ImageSize&) const = default;
};

/// The size in a PNG's IHDR chunk or a JPEG's frame header (SOFn); nullopt when the file is
/// neither or its header is cut short. A JPEG's EXIF orientation is not applied.
std::optional<ImageSize> imageFileSize(const std::filesystem::path& path);

}  // namespace ngpmpc
