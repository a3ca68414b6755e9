#pragma once
// ESDF files in OpenVDB form: a FloatGrid named "esdf", metres, negative inside, with an
// axis-aligned (possibly anisotropic) voxel transform.

#include <filesystem>

#include "ngpmpc/common/dense_grid.h"

namespace ngpmpc {

/// Writes every sample of `grid` as an active voxel of FloatGrid "esdf" whose index-to-world
/// map puts voxel (i, j, k) exactly at `grid.spec().point(i, j, k)`.
void writeEsdfVdb(const std::filesystem::path& path, const DenseGrid& grid);

/// Reads grid "esdf" (or the only FloatGrid in the file) into dense form over its active-voxel
/// bounding box; inactive voxels take the grid's background value. Throws std::runtime_error
/// naming the file and the problem (no float grid, rotated transform, empty grid, too large).
DenseGrid readEsdfVdb(const std::filesystem::path& path);

/// Reads either form, chosen by the file's contents (OpenVDB or NGPESDF1).
DenseGrid readEsdf(const std::filesystem::path& path);

}  // namespace ngpmpc
