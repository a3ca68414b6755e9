#pragma once
// A trained field saved for scoring again without training: the density grid that extraction
// starts from and the refined camera poses, as `DIR/density.esdf` and `DIR/poses.json`
// (`ngpmpc reconstruct --save-field DIR`; the benches re-extract from it for ablations).

#include <filesystem>
#include <vector>

#include <Eigen/Geometry>

#include "ngpmpc/common/dense_grid.h"
#include "ngpmpc/common/transforms_json.h"

namespace ngpmpc::recon {

inline void saveField(const std::filesystem::path& dir, const DenseGrid& density,
                      const ScanDataset& dataset, const std::vector<Eigen::Isometry3d>& poses) {
  std::filesystem::create_directories(dir);
  writeDenseGrid(dir / "density.esdf", density);
  ScanDataset refined = dataset;
  for (size_t n = 0; n < poses.size() && n < refined.frames.size(); ++n)
    refined.frames[n].T_base_camera = poses[n];
  writeTransformsJson(dir / "poses.json", refined);
}

inline void loadField(const std::filesystem::path& dir, DenseGrid* density,
                      std::vector<Eigen::Isometry3d>* poses) {
  *density = readDenseGrid(dir / "density.esdf");
  poses->clear();
  for (const ScanFrame& f : readTransformsJson(dir / "poses.json").frames)
    poses->push_back(f.T_base_camera);
}

}  // namespace ngpmpc::recon
