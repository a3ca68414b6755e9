// Extraction on analytic density fields: distances, signs, the unobserved rule, PLY output.

#include <gtest/gtest.h>

#include <functional>
#include <stdexcept>

#include "ngpmpc/recon/extraction.h"
#include "ngpmpc/recon/trainer.h"
#include "ngpmpc/sim/mesh_shape.h"

namespace ngpmpc::recon {
namespace {

// A "trained field" whose density is given: very dense inside `solid`, nearly empty outside.
class AnalyticField final : public RadianceFieldTrainer {
 public:
  explicit AnalyticField(std::function<bool(const Eigen::Vector3f&)> solid)
      : sigma_([solid = std::move(solid)](const Eigen::Vector3f& p) {
          return solid(p) ? 1e5f : 1e-2f;
        }) {}
  // Any density (1/m).
  struct Density {};
  AnalyticField(Density, std::function<float(const Eigen::Vector3f&)> sigma)
      : sigma_(std::move(sigma)) {}
  void step() override { throw std::logic_error("analytic field"); }
  const TrainingStats& stats() const override { return stats_; }
  void density(const float* xyz, int64_t n, float* sigma) const override {
    for (int64_t i = 0; i < n; ++i)
      sigma[i] = sigma_(Eigen::Vector3f(xyz[3 * i], xyz[3 * i + 1], xyz[3 * i + 2]));
  }
  void render(const float*, const float*, int64_t, float*, float*) const override {
    throw std::logic_error("analytic field");
  }
  std::vector<Eigen::Isometry3d> refinedPoses() const override { return {}; }
  const SceneBox& box() const override { return box_; }
  const TrainerConfig& config() const override { return config_; }

 private:
  std::function<float(const Eigen::Vector3f&)> sigma_;
  TrainingStats stats_;
  SceneBox box_;
  TrainerConfig config_;
};

const CameraIntrinsics kCamera = CameraIntrinsics::fromFov(320, 240, 70.0);

std::vector<Eigen::Isometry3d> ring(const Eigen::Vector3d& target, double radius, double height,
                                    int n) {
  std::vector<Eigen::Isometry3d> poses;
  for (int i = 0; i < n; ++i) {
    const double a = 2 * M_PI * i / n;
    poses.push_back(lookAt(
        target + Eigen::Vector3d(radius * std::cos(a), radius * std::sin(a), height), target));
  }
  return poses;
}

// A 5 cm sphere resting on the table, its density a step (no rise for the threshold to sit at
// the foot of).
ExtractionResult sphereOnTable(const ExtractionOptions& o) {
  const Eigen::Vector3f c(0.5f, 0.f, 0.05f);
  AnalyticField field(
      [&](const Eigen::Vector3f& p) { return p.z() < 0 || (p - c).norm() < 0.05f; });
  const Eigen::AlignedBox3d ws(Eigen::Vector3d(0.4, -0.1, 0.0), Eigen::Vector3d(0.6, 0.1, 0.12));
  return extractGeometry(field, kCamera, ring(c.cast<double>(), 0.35, 0.3, 12),
                         GridSpec::covering(ws.min(), ws.max(), 0.004), ws, o);
}

TEST(Extraction, SphereOnTableGivesItsSignedDistance) {
  const Eigen::Vector3d c(0.5, 0, 0.05);
  ExtractionOptions o;
  o.mesh_voxel_m = 0.002;
  // The crevice under the sphere is hidden from every camera; here only distances are checked.
  o.unobserved_free = true;
  // A step has no outward bias to take off.
  o.surface_offset_m = 0;
  const ExtractionResult r = sphereOnTable(o);
  const GridSpec spec = r.esdf.spec();
  ASSERT_GT(r.mesh.triangles.size(), 1000u);
  EXPECT_LT(r.open_edge_share, 1e-3);
  double worst = 0;
  int64_t near = 0;
  for (int i = 0; i < spec.dims.x(); ++i)
    for (int j = 0; j < spec.dims.y(); ++j)
      for (int k = 0; k < spec.dims.z(); ++k) {
        const Eigen::Vector3d p = spec.point(i, j, k);
        // min() of the two distances is exact outside; inside, only away from the contact
        // point, where the union's boundary is the crevice rather than the nearer surface.
        if ((p - Eigen::Vector3d(0.5, 0, 0)).norm() < 0.02) continue;
        const double truth = std::min((p - c).norm() - 0.05, p.z());
        const double err = std::abs(r.esdf.at(i, j, k) - truth);
        if (std::abs(truth) < 0.05) {
          worst = std::max(worst, err);
          ++near;
        }
        if (std::abs(truth) > 0.004) {
          // Away from the surface the sign is right.
          ASSERT_EQ(r.esdf.at(i, j, k) < 0, truth < 0) << p.transpose();
        }
      }
  EXPECT_GT(near, 10000);
  // A step-function density is located within a density voxel by marching cubes.
  EXPECT_LT(worst, 0.0025);
}

TEST(Extraction, SurfaceOffsetMovesTheZeroLevelInside) {
  ExtractionOptions o;
  o.unobserved_free = true;
  o.surface_offset_m = 0;
  const ExtractionResult flat = sphereOnTable(o);
  o.surface_offset_m = 0.001;
  const ExtractionResult shifted = sphereOnTable(o);
  ASSERT_EQ(flat.esdf.values().size(), shifted.esdf.values().size());
  for (size_t n = 0; n < flat.esdf.values().size(); ++n)
    ASSERT_NEAR(shifted.esdf.values()[n], flat.esdf.values()[n] + 0.001f, 1e-6f) << n;
  // The mesh stays where the density put it.
  EXPECT_EQ(shifted.mesh.vertices.size(), flat.mesh.vertices.size());
  // What lay solid within 1 mm of the surface is free now.
  int64_t freed = 0;
  for (size_t n = 0; n < flat.esdf.values().size(); ++n)
    freed += flat.esdf.values()[n] < 0 && shifted.esdf.values()[n] > 0;
  EXPECT_GT(freed, 100);
  // A negative offset is a safety margin: the obstacles grow by it.
  o.surface_offset_m = -0.002;
  const ExtractionResult grown = sphereOnTable(o);
  for (size_t n = 0; n < flat.esdf.values().size(); ++n)
    ASSERT_NEAR(grown.esdf.values()[n], flat.esdf.values()[n] - 0.002f, 1e-6f) << n;
  for (double bad : {-0.02, 0.01, std::nan("")}) {
    o.surface_offset_m = bad;
    try {
      sphereOnTable(o);
      FAIL() << "surface_offset_m " << bad << " was accepted";
    } catch (const std::invalid_argument& e) {
      EXPECT_NE(std::string(e.what()).find("surface_offset_m"), std::string::npos) << e.what();
    }
  }
}

// A sphere that is only a dense shell (a radiance field need not fill an object's inside) and a
// patch of haze no ray is stopped by. From depth maps the inside is solid and the haze free; a
// density threshold low enough to keep the haze cannot tell them apart.
TEST(DepthSurface, HazeIsFreeAndHollowInsidesStaySolid) {
  const Eigen::Vector3f c(0.5f, 0.f, 0.05f);
  const Eigen::AlignedBox3f haze(Eigen::Vector3f(0.48f, -0.095f, 0.03f),
                                 Eigen::Vector3f(0.52f, -0.06f, 0.07f));
  AnalyticField field(AnalyticField::Density{}, [&](const Eigen::Vector3f& p) -> float {
    const float r = (p - c).norm();
    if (p.z() < 0 || (r < 0.05f && r > 0.044f)) return 1e5f;
    return haze.contains(p) ? 5.f : 1e-2f;  // 4 cm of haze: transmittance about 0.8
  });
  const Eigen::AlignedBox3d ws(Eigen::Vector3d(0.4, -0.1, 0.0), Eigen::Vector3d(0.6, 0.1, 0.12));
  const GridSpec spec = GridSpec::covering(ws.min(), ws.max(), 0.004);
  const std::vector<Eigen::Isometry3d> poses = ring(c.cast<double>(), 0.35, 0.3, 12);
  ExtractionOptions o;
  o.surface = SurfaceSource::kDepth;
  const ExtractionResult depth = extractGeometry(field, kCamera, poses, spec, ws, o);
  EXPECT_LT(depth.esdf.sample(c.cast<double>()), -0.04f);                   // the hollow centre
  EXPECT_GT(depth.esdf.sample(Eigen::Vector3d(0.5, -0.08, 0.05)), 0.005f);  // the haze
  EXPECT_GT(depth.esdf.sample(Eigen::Vector3d(0.5, 0.0, 0.11)), 0.005f);    // above the sphere
  // The sphere's surface is where the shell starts.
  EXPECT_NEAR(depth.esdf.sample(Eigen::Vector3d(0.5, 0.0, 0.115)), 0.015, 0.002);

  // Fusion (the median of the cameras' truncated distances) agrees on all three.
  ExtractionOptions fused = o;
  fused.fusion_quantile = 0.5;
  const ExtractionResult median = extractGeometry(field, kCamera, poses, spec, ws, fused);
  EXPECT_LT(median.esdf.sample(c.cast<double>()), -0.04f);
  EXPECT_GT(median.esdf.sample(Eigen::Vector3d(0.5, -0.08, 0.05)), 0.005f);
  EXPECT_NEAR(median.esdf.sample(Eigen::Vector3d(0.5, 0.0, 0.115)), 0.015, 0.002);
  for (auto bad :
       {std::function<void(ExtractionOptions&)>([](auto& e) { e.carve_views = 0; }),
        std::function<void(ExtractionOptions&)>([](auto& e) { e.carve_views = 17; }),
        std::function<void(ExtractionOptions&)>([](auto& e) { e.fusion_quantile = 0; }),
        std::function<void(ExtractionOptions&)>([](auto& e) { e.fusion_quantile = 1.5; })}) {
    ExtractionOptions b = o;
    bad(b);
    EXPECT_THROW(extractGeometry(field, kCamera, poses, spec, ws, b), std::invalid_argument);
  }

  o.surface = SurfaceSource::kDensity;
  o.density_threshold = 3;
  o.carve_floaters = false;  // the threshold alone
  o.haze_peak_density = 0;
  const ExtractionResult thr = extractGeometry(field, kCamera, poses, spec, ws, o);
  EXPECT_LT(thr.esdf.sample(Eigen::Vector3d(0.5, -0.08, 0.05)), 0.f);  // haze is an obstacle
  o.carve_floaters = true;  // which floater carving frees
  const ExtractionResult carved = extractGeometry(field, kCamera, poses, spec, ws, o);
  EXPECT_GT(carved.esdf.sample(Eigen::Vector3d(0.5, -0.08, 0.05)), 0.f);

  // A depth map stops where the transmittance falls to the level asked.
  const GridSpec dspec = densityGridSpec(spec, ws, o);
  const DenseGrid sigma = sampleDensity(field, dspec);
  const DepthMaps maps = renderDepthMaps(sigma, kCamera, {poses[0]}, 0.25, 0.5);
  const int a = int(std::lround(maps.cx)), b = int(std::lround(maps.cy));
  const float expected = float((c.cast<double>() - poses[0].translation()).norm() - 0.05);
  EXPECT_NEAR(maps.range_m[0][size_t(b) * maps.width + a], expected, 0.003);
  EXPECT_THROW(renderDepthMaps(sigma, kCamera, poses, 0.0, 0.5), std::invalid_argument);
  EXPECT_THROW(renderDepthMaps(sigma, kCamera, poses, 0.5, 1.0), std::invalid_argument);
}

// A thin slab above a 30/m threshold that every ray sees through (a floater), beside a
// solid sphere: floater carving frees the slab and leaves the sphere as the threshold made it.
TEST(FloaterCarving, SlabSeenThroughIsFreedAndTheSphereStays) {
  const Eigen::Vector3f c(0.5f, 0.f, 0.05f);
  const Eigen::AlignedBox3f slab(Eigen::Vector3f(0.47f, -0.095f, 0.07f),
                                 Eigen::Vector3f(0.53f, -0.06f, 0.08f));
  AnalyticField field(AnalyticField::Density{}, [&](const Eigen::Vector3f& p) -> float {
    if (p.z() < 0 || (p - c).norm() < 0.05f) return 1e5f;
    return slab.contains(p) ? 35.f : 1e-2f;  // 1 cm at 35/m: transmittance 0.6 to 0.7
  });
  const Eigen::AlignedBox3d ws(Eigen::Vector3d(0.4, -0.1, 0.0), Eigen::Vector3d(0.6, 0.1, 0.12));
  const GridSpec spec = GridSpec::covering(ws.min(), ws.max(), 0.004);
  const std::vector<Eigen::Isometry3d> poses = ring(c.cast<double>(), 0.35, 0.3, 12);
  const Eigen::Vector3d in_slab(0.5, -0.08, 0.075), on_top(0.5, 0.0, 0.115);
  ExtractionOptions o;
  o.density_threshold = 30;  // under the slab's density
  o.carve_floaters = false;
  o.haze_peak_density = 0;  // the haze rule would free the slab too (HazeRemoval)
  const ExtractionResult plain = extractGeometry(field, kCamera, poses, spec, ws, o);
  EXPECT_LT(plain.esdf.sample(in_slab), 0.f);  // the threshold alone keeps the floater
  EXPECT_EQ(plain.floater_voxels, 0);
  o.carve_floaters = true;
  const ExtractionResult carved = extractGeometry(field, kCamera, poses, spec, ws, o);
  EXPECT_GT(carved.floater_voxels, 0);
  EXPECT_GT(carved.esdf.sample(in_slab), 0.f);
  EXPECT_LT(carved.esdf.sample(c.cast<double>()), -0.04f);
  EXPECT_NEAR(carved.esdf.sample(on_top), plain.esdf.sample(on_top), 0.001);
  EXPECT_NEAR(carved.esdf.sample(on_top), 0.015, 0.002);
  o.floater_margin_m = -0.001;
  EXPECT_THROW(extractGeometry(field, kCamera, poses, spec, ws, o), std::invalid_argument);
}

// A dense speck in the air is freed; the sphere resting on the table, the table, and a larger
// block in the air stay.
// Every pixel of a depth map over a uniform layer of density: the ray stops where its optical
// depth through the layer reaches -log(transmittance), and rays that miss it see nothing.
TEST(DepthMaps, EveryRayStopsAtItsOpticalDepthInAUniformLayer) {
  const float layer_top = 0.06f, sigma = 100.f;  // 1/m, from the grid's bottom up to the top
  const GridSpec g =
      GridSpec::covering(Eigen::Vector3d(0.3, -0.2, 0.0), Eigen::Vector3d(0.7, 0.2, 0.1), 0.002);
  DenseGrid density(g);
  for (int i = 0; i < g.dims.x(); ++i)
    for (int j = 0; j < g.dims.y(); ++j)
      for (int k = 0; k < g.dims.z(); ++k)
        density.at(i, j, k) = g.point(i, j, k).z() <= layer_top ? sigma : 0.01f;
  const std::vector<Eigen::Isometry3d> poses = {
      lookAt(Eigen::Vector3d(0.5, 0.0, 0.4), Eigen::Vector3d(0.52, 0.01, 0.0)),
      lookAt(Eigen::Vector3d(0.35, 0.1, 0.25), Eigen::Vector3d(0.55, -0.05, 0.0))};
  const double transmittance = 0.5;
  const DepthMaps maps = renderDepthMaps(density, kCamera, poses, 0.5, transmittance);
  const double inside = -std::log(transmittance) / sigma;  // along the ray, past the top
  int checked = 0, missed = 0;
  double worst = 0;
  std::string where;
  for (size_t v = 0; v < poses.size(); ++v)
    for (int b = 0; b < maps.height; ++b)
      for (int a = 0; a < maps.width; ++a) {
        const Eigen::Vector3d d =
            (poses[v].linear() *
             Eigen::Vector3d((a - maps.cx) / maps.fx, (b - maps.cy) / maps.fy, 1).normalized());
        const Eigen::Vector3d o = poses[v].translation();
        const float range = maps.range_m[v][size_t(b) * maps.width + a];
        const double t_top = (layer_top - o.z()) / d.z();
        const Eigen::Vector3d top = o + t_top * d, stop = o + (t_top + inside) * d;
        // Clear of the grid's sides (where a ray may leave before it stops), both at the top
        // and where it stops.
        const auto clear = [&](const Eigen::Vector3d& p) {
          return p.x() > 0.31 && p.x() < 0.69 && p.y() > -0.19 && p.y() < 0.19;
        };
        if (d.z() > -0.2 || !clear(top) || !clear(stop)) {
          if (d.z() > 0) missed += std::isinf(range) ? 0 : 1;  // looking up: nothing to hit
          continue;
        }
        // The layer's top edge is smeared over a voxel by the interpolation.
        const double excess = std::abs(range - (t_top + inside)) - 0.002 / -d.z();
        if (excess > worst) {
          worst = excess;
          where = "view " + std::to_string(v) + ", pixel " + std::to_string(a) + ", " +
                  std::to_string(b) + ": " + std::to_string(range) + " m against " +
                  std::to_string(t_top + inside);
        }
        ++checked;
      }
  EXPECT_EQ(worst, 0) << where;
  EXPECT_GT(checked, 5000);
  EXPECT_EQ(missed, 0);
}

TEST(SpeckRemoval, SmallDensityInTheAirIsFreed) {
  const Eigen::Vector3f c(0.5f, 0.f, 0.04f);
  const Eigen::AlignedBox3f speck(Eigen::Vector3f(0.45f, -0.07f, 0.09f),
                                  Eigen::Vector3f(0.456f, -0.064f, 0.096f));
  const Eigen::AlignedBox3f block(Eigen::Vector3f(0.55f, 0.04f, 0.07f),
                                  Eigen::Vector3f(0.58f, 0.07f, 0.1f));
  AnalyticField field([&](const Eigen::Vector3f& p) {
    return p.z() < 0 || (p - c).norm() < 0.041f || speck.contains(p) || block.contains(p);
  });
  const Eigen::AlignedBox3d ws(Eigen::Vector3d(0.4, -0.1, 0.0), Eigen::Vector3d(0.6, 0.1, 0.12));
  const GridSpec spec = GridSpec::covering(ws.min(), ws.max(), 0.004);
  const std::vector<Eigen::Isometry3d> poses = ring(c.cast<double>(), 0.35, 0.3, 12);
  const Eigen::Vector3d in_speck(0.453, -0.067, 0.093), in_block(0.565, 0.055, 0.085);
  ExtractionOptions o;
  o.carve_floaters = false;
  o.min_component_m3 = 0;
  o.surface_offset_m = 0;  // a 6 mm speck on a 4 mm ESDF grid: only the rule is tested
  const ExtractionResult kept = extractGeometry(field, kCamera, poses, spec, ws, o);
  EXPECT_LT(kept.esdf.sample(in_speck), 0.f);
  EXPECT_EQ(kept.speck_voxels, 0);
  o.min_component_m3 = 2e-6;  // the speck is 0.2 cm^3, the block 27 cm^3
  const ExtractionResult cleaned = extractGeometry(field, kCamera, poses, spec, ws, o);
  EXPECT_GT(cleaned.speck_voxels, 0);
  EXPECT_GT(cleaned.esdf.sample(in_speck), 0.f);
  EXPECT_LT(cleaned.esdf.sample(in_block), 0.f);
  EXPECT_LT(cleaned.esdf.sample(c.cast<double>()), -0.03f);
  EXPECT_NEAR(cleaned.esdf.sample(Eigen::Vector3d(0.45, 0.05, 0.006)), 0.006, 0.003);  // table
  o.min_component_m3 = -1;
  EXPECT_THROW(extractGeometry(field, kCamera, poses, spec, ws, o), std::invalid_argument);
}

// The rules that assume a table (TableRules): on a floating object with no table under it, on
// keeps the grounded-speck exemption's view of the world (the speck is freed, the floor made
// solid); if_found finds no plane and runs none of them; off never does. With a table under
// the same object if_found finds it and runs them all.
TEST(TableRules, WithNoTableTheTableRulesStayOffUnlessForced) {
  const Eigen::Vector3f c(0.5f, 0.f, 0.06f);
  const Eigen::AlignedBox3f speck(Eigen::Vector3f(0.45f, -0.07f, 0.09f),
                                  Eigen::Vector3f(0.456f, -0.064f, 0.096f));
  const Eigen::AlignedBox3d ws(Eigen::Vector3d(0.4, -0.1, 0.0), Eigen::Vector3d(0.6, 0.1, 0.12));
  const GridSpec spec = GridSpec::covering(ws.min(), ws.max(), 0.004);
  const std::vector<Eigen::Isometry3d> poses = ring(c.cast<double>(), 0.35, 0.3, 12);
  const Eigen::Vector3d in_speck(0.453, -0.067, 0.093), below(0.44, 0.07, -0.006);
  for (const bool table : {false, true}) {
    AnalyticField field([&](const Eigen::Vector3f& p) {
      return (table && p.z() < 0) || (p - c).norm() < 0.04f || speck.contains(p);
    });
    ExtractionOptions o;
    o.carve_floaters = false;
    o.surface_offset_m = 0;
    o.unobserved_free = true;  // the rules alone
    // The fitted plane (none without a table), so that the floor below is the floor rule's;
    // with kFloor the table layer makes it solid first (TableFromFloor).
    o.table_plane = TablePlaneSource::kFit;
    for (const TableRules rules : {TableRules::kOn, TableRules::kIfFound, TableRules::kOff}) {
      SCOPED_TRACE(std::string(table ? "table, " : "no table, ") + (rules == TableRules::kOn ? "on"
                                                                    : rules == TableRules::kOff
                                                                        ? "off"
                                                                        : "if_found"));
      o.table_rules = rules;
      const ExtractionResult r = extractGeometry(field, kCamera, poses, spec, ws, o);
      const bool applied = rules == TableRules::kOn || (rules == TableRules::kIfFound && table);
      EXPECT_EQ(r.table_rules_applied, applied);
      EXPECT_EQ(r.table.found, table && rules != TableRules::kOff);
      EXPECT_EQ(r.speck_voxels > 0, applied);
      EXPECT_EQ(r.esdf.sample(in_speck) < 0.f, !applied);
      if (!table) {
        EXPECT_EQ(r.floor_voxels > 0, applied);
        EXPECT_EQ(r.occupancy.sample(below) < 0.f, applied);
      }
      EXPECT_LT(r.esdf.sample(c.cast<double>()), -0.03f);  // the object in every case
      if (!applied) {
        EXPECT_EQ(r.roof_voxels + r.table_columns, 0);
      }
    }
  }
}

// A table without density (an untextured top the field did not learn) with a sphere on it: the
// ESDF knows no table, unless the workspace floor is solid. The rule only adds solid space.
TEST(WorkspaceFloor, AnUnseenTableTopComesBackAsTheWorkspaceFloor) {
  const Eigen::Vector3f c(0.5f, 0.f, 0.05f);
  AnalyticField field([&](const Eigen::Vector3f& p) { return (p - c).norm() < 0.05f; });
  const Eigen::AlignedBox3d ws(Eigen::Vector3d(0.4, -0.1, 0.0), Eigen::Vector3d(0.6, 0.1, 0.12));
  const GridSpec spec = GridSpec::covering(ws.min(), ws.max(), 0.004);
  const std::vector<Eigen::Isometry3d> poses = ring(c.cast<double>(), 0.35, 0.3, 12);
  ExtractionOptions o;
  o.surface_offset_m = 0;
  o.unobserved_free = true;  // the cameras see through the missing table: the rule alone
  o.table_plane = TablePlaneSource::kFit;  // no plane found: no table layer either
  o.workspace_floor = false;
  const ExtractionResult without = extractGeometry(field, kCamera, poses, spec, ws, o);
  const Eigen::Vector3d above_table(0.44, 0.07, 0.02);
  EXPECT_GT(without.esdf.sample(above_table), 0.03f);  // nearest surface: the sphere
  EXPECT_EQ(without.floor_voxels, 0);
  o.workspace_floor = true;
  const ExtractionResult with = extractGeometry(field, kCamera, poses, spec, ws, o);
  EXPECT_GT(with.floor_voxels, 0);
  EXPECT_NEAR(with.esdf.sample(above_table), 0.02, 0.002);  // to the floor, on its face
  EXPECT_LT(with.occupancy.sample(Eigen::Vector3d(0.44, 0.07, -0.006)), 0.f);  // under it
  EXPECT_LT(with.esdf.sample(c.cast<double>()), -0.04f);  // the sphere as before
  EXPECT_NEAR(with.esdf.sample(Eigen::Vector3d(0.5, 0.0, 0.11)),
              without.esdf.sample(Eigen::Vector3d(0.5, 0.0, 0.11)), 0.002);
}

// A slab of low density (haze, 50/m, over a 30/m threshold) in the air is freed; the sphere and the
// table, whose density rises steeply at their surfaces, stay, and so does the sphere's hidden
// inside.
TEST(HazeRemoval, LowPlateauIsFreedAndSurfacesStay) {
  const Eigen::Vector3f c(0.5f, 0.f, 0.04f);
  const Eigen::AlignedBox3f haze(Eigen::Vector3f(0.42f, -0.09f, 0.06f),
                                 Eigen::Vector3f(0.47f, -0.04f, 0.09f));
  AnalyticField field(AnalyticField::Density{}, [&](const Eigen::Vector3f& p) {
    if (p.z() < 0) return 1e4f;
    if ((p - c).norm() < 0.041f) return (p - c).norm() > 0.035f ? 1e4f : 40.f;  // shell, soft core
    return haze.contains(p) ? 50.f : 1e-2f;
  });
  const Eigen::AlignedBox3d ws(Eigen::Vector3d(0.4, -0.1, 0.0), Eigen::Vector3d(0.6, 0.1, 0.12));
  const GridSpec spec = GridSpec::covering(ws.min(), ws.max(), 0.004);
  const std::vector<Eigen::Isometry3d> poses = ring(c.cast<double>(), 0.35, 0.3, 12);
  const Eigen::Vector3d in_haze(0.445, -0.065, 0.075);
  ExtractionOptions o;
  o.density_threshold = 30;  // under the haze's density
  o.carve_floaters = false;
  o.min_component_m3 = 0;
  o.haze_peak_density = 0;
  const ExtractionResult kept = extractGeometry(field, kCamera, poses, spec, ws, o);
  EXPECT_LT(kept.esdf.sample(in_haze), 0.f);
  EXPECT_EQ(kept.haze_voxels, 0);
  o.haze_peak_density = 100;
  o.haze_radius_m = 0.01;
  const ExtractionResult cleaned = extractGeometry(field, kCamera, poses, spec, ws, o);
  EXPECT_GT(cleaned.haze_voxels, 0);
  EXPECT_GT(cleaned.esdf.sample(in_haze), 0.f);
  EXPECT_LT(cleaned.esdf.sample(c.cast<double>()), -0.03f);  // the core: freed, then hidden
  EXPECT_NEAR(cleaned.esdf.sample(Eigen::Vector3d(0.45, 0.05, 0.006)), 0.006, 0.003);  // table
  o.haze_peak_density = -1;
  EXPECT_THROW(extractGeometry(field, kCamera, poses, spec, ws, o), std::invalid_argument);
  o.haze_peak_density = 100;
  o.haze_radius_m = 0.2;
  EXPECT_THROW(extractGeometry(field, kCamera, poses, spec, ws, o), std::invalid_argument);
}

// A trained-looking table: a soft, slightly tilted ridge of density (the threshold's surface
// lies 4.5 mm above its top), a layer of haze on one part, a hole where the table came out
// weak, a box with dense walls and an under-dense inside, and a low dense plate.
class TableFlattening : public ::testing::Test {
 protected:
  static float top(float x, float y) { return 0.001f + 0.004f * (x - 0.5f) + 0.002f * y; }
  static float sigma(const Eigen::Vector3f& p) {
    const float h = p.z() - top(p.x(), p.y());
    const auto in = [&](float x0, float x1, float y0, float y1, float z1) {
      return p.x() > x0 && p.x() < x1 && p.y() > y0 && p.y() < y1 && h > -0.02f && h < z1;
    };
    if (in(0.46f, 0.54f, -0.04f, 0.04f, 0.06f))
      return in(0.464f, 0.536f, -0.036f, 0.036f, 0.056f) ? 10.f : 5e3f;  // the box
    if (in(0.56f, 0.59f, -0.08f, -0.04f, 0.006f)) return 3e3f;           // the plate
    if (in(0.56f, 0.59f, 0.05f, 0.08f, 1.f)) return 10.f;                // the hole
    const float table = 300.f * std::exp(-h * h / (0.003f * 0.003f)) + (h < 0 ? 20.f : 0.f);
    return table + (in(0.42f, 0.46f, 0.04f, 0.09f, 0.012f) ? 60.f : 0.f);  // haze
  }
  ExtractionResult run(const ExtractionOptions& o) {
    AnalyticField field(AnalyticField::Density{}, &TableFlattening::sigma);
    return extractGeometry(field, kCamera, ring(Eigen::Vector3d(0.5, 0, 0.03), 0.35, 0.3, 12),
                           GridSpec::covering(ws_.min(), ws_.max(), 0.004), ws_, o);
  }
  const Eigen::AlignedBox3d ws_{Eigen::Vector3d(0.4, -0.1, 0.0), Eigen::Vector3d(0.6, 0.1, 0.12)};
};

TEST_F(TableFlattening, SoftTopIsPutOnItsPlaneAndObjectsStay) {
  ExtractionOptions on;
  on.surface_offset_m = 0;                  // distances to where the rule put the surface
  on.table_plane = TablePlaneSource::kFit;  // the fitted plane's own rule
  on.table_layer_clearance_m = 0;
  const ExtractionResult r = run(on);
  ASSERT_TRUE(r.table.found);
  EXPECT_NEAR(r.table.z(0.5, 0.0), top(0.5f, 0.f), 5e-4);
  EXPECT_NEAR(r.table.b, 0.004, 1e-3);
  EXPECT_NEAR(r.table.c, 0.002, 1e-3);
  EXPECT_GT(r.table.support, 0.5);
  EXPECT_GT(r.table_columns, 0);
  const auto at = [&](double x, double y, double h) {
    return double(r.esdf.sample(Eigen::Vector3d(x, y, top(float(x), float(y)) + h)));
  };
  EXPECT_NEAR(at(0.45, -0.07, 0.003), 0.003, 1e-3);                           // the open table
  EXPECT_NEAR(at(0.44, 0.065, 0.006), 0.006, 1.5e-3);                         // over the haze
  EXPECT_LT(r.occupancy.sample(Eigen::Vector3d(0.575, 0.065, -0.004)), 0.f);  // the hole
  EXPECT_LT(at(0.5, 0.0, 0.03), -0.01);                                       // inside the box
  EXPECT_LT(at(0.5, 0.0, 0.004), 0.0);                                        // its bottom
  EXPECT_LT(at(0.575, -0.06, 0.003), 0.0);                                    // the plate
  // Without the rule: the threshold's surface 4.5 mm up, the haze solid, the hole open.
  ExtractionOptions off = on;
  off.table_layer_m = 0;
  off.workspace_floor = false;  // the table rule's own effect (the floor would close the hole)
  const ExtractionResult k = run(off);
  EXPECT_FALSE(k.table.found);
  EXPECT_EQ(k.table_columns, 0);
  const auto kept = [&](double x, double y, double h) {
    return double(k.esdf.sample(Eigen::Vector3d(x, y, top(float(x), float(y)) + h)));
  };
  EXPECT_LT(kept(0.45, -0.07, 0.003), 0.0);
  EXPECT_LT(kept(0.44, 0.065, 0.006), 0.0);
  EXPECT_GT(k.occupancy.sample(Eigen::Vector3d(0.575, 0.065, -0.004)), 0.f);
}

// Each stage of the density chain reports, in the order it ran, what it changed: the counts
// the result keeps per rule are the stages' own sign changes.
TEST_F(TableFlattening, EachStageReportsWhatItChangedInOrder) {
  const ExtractionResult r = run(ExtractionOptions{});
  std::vector<std::string> names;
  for (const StageReport& s : r.stages) names.push_back(s.name);
  EXPECT_EQ(names,
            (std::vector<std::string>{"floaters", "haze", "table plane", "specks", "table layer",
                                      "roof fill", "workspace floor", "visibility"}));
  const auto find = [&](const std::string& name) {
    for (const StageReport& s : r.stages)
      if (s.name == name) return s;
    ADD_FAILURE() << "no stage " << name;
    return StageReport{};
  };
  EXPECT_EQ(find("floaters").freed, r.floater_voxels);
  EXPECT_EQ(find("haze").freed, r.haze_voxels);
  EXPECT_EQ(find("specks").freed, r.speck_voxels);
  EXPECT_EQ(find("roof fill").made_solid, r.roof_voxels);
  EXPECT_EQ(find("workspace floor").made_solid, r.floor_voxels);
  EXPECT_EQ(find("visibility").made_solid, r.unobserved_voxels);
  const StageReport plane = find("table plane");
  EXPECT_EQ(plane.freed + plane.made_solid, 0);  // a fit: it changes nothing
  const StageReport layer = find("table layer");
  EXPECT_GT(layer.freed, 0);       // the haze and the soft top over the plane
  EXPECT_GT(layer.made_solid, 0);  // the hole under it
  double total = 0;
  for (const StageReport& s : r.stages) {
    EXPECT_GE(s.seconds, 0.0) << s.name;
    total += s.seconds;
  }
  EXPECT_NEAR(r.seconds_floaters + r.seconds_visibility, total, 1e-9);
}

TEST_F(TableFlattening, NoTableNoPlaneAndBadValuesNamed) {
  AnalyticField ball([](const Eigen::Vector3f& p) {
    return (p - Eigen::Vector3f(0.5f, 0.f, 0.06f)).norm() < 0.03f;
  });
  const TablePlane none = fitTablePlane(
      sampleDensity(ball, densityGridSpec(GridSpec::covering(ws_.min(), ws_.max(), 0.004), ws_,
                                          ExtractionOptions{})),
      ws_, 30.0);
  EXPECT_FALSE(none.found);
  EXPECT_LT(none.support, 0.2);
  ExtractionOptions o;
  o.table_layer_m = -0.01;
  try {
    run(o);
    FAIL() << "a negative table_layer_m was accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("table_layer_m"), std::string::npos) << e.what();
  }
  o.table_layer_m = 0.015;
  o.table_layer_peak_density = -1;
  EXPECT_THROW(run(o), std::invalid_argument);
}

// The workspace's bottom face (z = 0) as the table top (ExtractionOptions::table_plane). The
// trained table is a soft ridge whose peak lies 2.5 mm above the true top, as trained tables do;
// in the second field the table carries no density at all (untextured) and haze spots of 80/m
// lie over it at heights that differ from column to column, so that no plane is found. A dense
// box stands on both.
class TableFromFloor : public ::testing::Test {
 protected:
  static bool inBox(const Eigen::Vector3f& p) {
    return p.x() > 0.46f && p.x() < 0.54f && p.y() > -0.04f && p.y() < 0.04f && p.z() < 0.05f;
  }
  static float ridge(const Eigen::Vector3f& p) {
    if (inBox(p)) return 5e3f;
    const float h = p.z() - 0.0025f;
    return 300.f * std::exp(-h * h / (0.003f * 0.003f)) + (p.z() < 0 ? 20.f : 0.f);
  }
  // Spots in a third of the 1 cm patches, at 2, 6 or 10 mm: at most a ninth of the columns
  // agree on a height. Negative where a patch has none.
  static float spotCentre(float x, float y) {
    const int ix = int(std::floor(x / 0.01f)), iy = int(std::floor(y / 0.01f));
    if (((ix + iy) % 3 + 3) % 3 != 0) return -1.f;
    return 0.002f + 0.004f * float(((ix * 7 + iy * 3) % 3 + 3) % 3);
  }
  // A low, weak lip (80/m, 5 mm high) along the box's -x side: part of the object, with no
  // dense density in its columns.
  static bool inLip(const Eigen::Vector3f& p) {
    return p.x() > 0.456f && p.x() <= 0.46f && std::abs(p.y()) < 0.04f && p.z() < 0.005f;
  }
  static float spots(const Eigen::Vector3f& p) {
    if (inBox(p)) return 5e3f;
    if (inLip(p)) return 80.f;
    const float centre = spotCentre(p.x(), p.y());
    return centre > 0 && std::abs(p.z() - centre) < 0.0015f ? 80.f : 2.f;
  }
  ExtractionResult run(float (*sigma)(const Eigen::Vector3f&), ExtractionOptions o) {
    o.surface_offset_m = 0;   // distances to where the rules put the surface
    o.haze_peak_density = 0;  // the table rules' own effect: the haze and speck rules would
    o.min_component_m3 = 0;   // free the spots
    o.carve_floaters = false;
    AnalyticField field(AnalyticField::Density{}, sigma);
    return extractGeometry(field, kCamera, ring(Eigen::Vector3d(0.5, 0, 0.03), 0.35, 0.3, 12),
                           GridSpec::covering(ws_.min(), ws_.max(), 0.002), ws_, o);
  }
  const Eigen::AlignedBox3d ws_{Eigen::Vector3d(0.4, -0.1, 0.0), Eigen::Vector3d(0.6, 0.1, 0.12)};
};

TEST_F(TableFromFloor, TheFloorReplacesARaisedOrMissingFitAndObjectsStay) {
  const Eigen::Vector3d open_table(0.43, -0.07, 0.0015), box(0.5, 0.0, 0.02);
  ExtractionOptions fit, floor, fit_or_floor;
  for (ExtractionOptions* o : {&fit, &floor, &fit_or_floor}) o->table_layer_clearance_m = 0;
  fit.table_plane = TablePlaneSource::kFit;
  floor.table_plane = TablePlaneSource::kFloor;
  fit_or_floor.table_plane = TablePlaneSource::kFitOrFloor;
  // The ridge: the fit finds it 2.5 mm up and puts the surface there; the floor puts it at 0.
  const ExtractionResult a = run(&TableFromFloor::ridge, fit);
  ASSERT_TRUE(a.table.found);
  EXPECT_NEAR(a.table.a, 0.0025, 7e-4);
  EXPECT_FALSE(a.table_from_floor);
  EXPECT_LT(a.esdf.sample(open_table), 0.f);
  const ExtractionResult b = run(&TableFromFloor::ridge, floor);
  EXPECT_TRUE(b.table_from_floor);
  EXPECT_GT(b.table_columns, 0);
  EXPECT_NEAR(b.esdf.sample(open_table), 0.0015, 7e-4);
  EXPECT_LT(b.esdf.sample(box), -0.01f);
  // fit_or_floor keeps a found fit.
  EXPECT_FALSE(run(&TableFromFloor::ridge, fit_or_floor).table_from_floor);
  // The spots: no plane; the fit leaves them solid, fit_or_floor flattens onto the floor.
  const ExtractionResult c = run(&TableFromFloor::spots, fit);
  ASSERT_FALSE(c.table.found);
  EXPECT_EQ(c.table_columns, 0);
  // The patch at x 0.44-0.45, y -0.08 to -0.07 (ix 44, iy -8) holds a spot at 10 mm.
  ASSERT_NEAR(spotCentre(0.445f, -0.075f), 0.010f, 1e-6f);
  const Eigen::Vector3d in_spot(0.445, -0.075, 0.010);
  EXPECT_LT(c.esdf.sample(in_spot), 0.f);
  const ExtractionResult d = run(&TableFromFloor::spots, fit_or_floor);
  EXPECT_TRUE(d.table_from_floor);
  EXPECT_GT(d.table_columns, 0);
  EXPECT_NEAR(d.esdf.sample(in_spot), in_spot.z(), 1e-3);
  EXPECT_LT(d.esdf.sample(box), -0.01f);
  EXPECT_LT(d.occupancy.sample(Eigen::Vector3d(0.445, -0.075, -0.004)), 0.f);  // under the floor
  // Without a clearance the weak lip is flattened with the table; 4 mm (two columns) keeps it.
  const Eigen::Vector3d lip(0.458, 0.0, 0.002);
  EXPECT_GT(d.esdf.sample(lip), 0.f);
  fit_or_floor.table_layer_clearance_m = 0.004;
  const ExtractionResult kept = run(&TableFromFloor::spots, fit_or_floor);
  EXPECT_LT(kept.esdf.sample(lip), 0.f);
  EXPECT_LT(kept.table_columns, d.table_columns);
  EXPECT_NEAR(kept.esdf.sample(in_spot), in_spot.z(), 1e-3);  // far from the box: flattened
  fit_or_floor.table_layer_clearance_m = 0;
  // Data not known to stand on a table (if_found): the floor never stands in for the fit.
  fit_or_floor.table_rules = TableRules::kIfFound;
  const ExtractionResult e = run(&TableFromFloor::spots, fit_or_floor);
  EXPECT_FALSE(e.table_from_floor);
  EXPECT_EQ(e.table_columns, 0);
}

// A box whose top is dense and whose side walls stay under the surface threshold (seen only at
// grazing angles), with an under-dense inside (12/m), and a dense shelf with
// clear air under it, on a soft table; a low ring of cameras looks at the box through its weak
// walls.
class RoofFill : public ::testing::Test {
 protected:
  static float sigma(const Eigen::Vector3f& p) {
    const float h = p.z();
    const auto in = [&](float x0, float x1, float y0, float y1, float z0, float z1) {
      return p.x() > x0 && p.x() < x1 && p.y() > y0 && p.y() < y1 && h > z0 && h < z1;
    };
    if (in(0.46f, 0.54f, -0.04f, 0.04f, -0.02f, 0.05f)) {
      if (h > 0.044f) return 5e3f;                                          // the top
      return in(0.464f, 0.536f, -0.036f, 0.036f, -1.f, 1.f) ? 12.f : 15.f;  // inside, walls
    }
    if (in(0.56f, 0.59f, -0.08f, -0.04f, 0.04f, 0.046f)) return 3e3f;  // the shelf
    return 300.f * std::exp(-h * h / (0.003f * 0.003f)) + (h < 0 ? 20.f : 0.5f);
  }
  ExtractionResult run(const ExtractionOptions& o) {
    AnalyticField field(AnalyticField::Density{}, &RoofFill::sigma);
    std::vector<Eigen::Isometry3d> poses = ring(Eigen::Vector3d(0.5, 0, 0.03), 0.35, 0.3, 12);
    for (const Eigen::Isometry3d& T : ring(Eigen::Vector3d(0.5, 0, 0.02), 0.35, 0.005, 12))
      poses.push_back(T);
    return extractGeometry(field, kCamera, poses, GridSpec::covering(ws_.min(), ws_.max(), 0.004),
                           ws_, o);
  }
  const Eigen::AlignedBox3d ws_{Eigen::Vector3d(0.4, -0.1, 0.0), Eigen::Vector3d(0.6, 0.1, 0.12)};
};

TEST_F(RoofFill, UnseenInsideIsSolidAndClearAirUnderAShelfStaysFree) {
  ExtractionOptions o;  // the defaults: a 50/m surface, the roof rule at 5/m
  const ExtractionResult r = run(o);
  EXPECT_GT(r.roof_voxels, 0);
  EXPECT_LT(r.esdf.sample(Eigen::Vector3d(0.5, 0.0, 0.02)), -0.01f);      // the inside
  EXPECT_LT(r.esdf.sample(Eigen::Vector3d(0.5, 0.0, 0.006)), 0.f);        // down to the table
  EXPECT_GT(r.esdf.sample(Eigen::Vector3d(0.575, -0.06, 0.02)), 0.005f);  // under the shelf
  EXPECT_GT(r.esdf.sample(Eigen::Vector3d(0.5, 0.07, 0.02)), 0.01f);      // beside the box
  // Without the rule the low cameras see the inside through the weak walls: free.
  o.roof_fill_density = 0;
  const ExtractionResult k = run(o);
  EXPECT_EQ(k.roof_voxels, 0);
  EXPECT_GT(k.esdf.sample(Eigen::Vector3d(0.5, 0.0, 0.02)), 0.f);
  o.roof_fill_density = -1;
  try {
    run(o);
    FAIL() << "a negative roof_fill_density was accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("roof_fill_density"), std::string::npos) << e.what();
  }
}

// A wall stands between every camera and the box behind it.
class HiddenBox : public ::testing::TestWithParam<SurfaceSource> {
 protected:
  ExtractionResult run(bool unobserved_free) {
    AnalyticField field([](const Eigen::Vector3f& p) {
      const bool wall = p.x() > 0.5f && p.x() < 0.52f && std::abs(p.y()) < 0.2f && p.z() < 0.2f;
      return p.z() < 0 || wall;
    });
    std::vector<Eigen::Isometry3d> poses;
    for (double y : {-0.05, 0.0, 0.05})
      for (double z : {0.06, 0.1})
        poses.push_back(lookAt(Eigen::Vector3d(0.2, y, z), Eigen::Vector3d(0.6, y, z)));
    ExtractionOptions o;
    o.surface = GetParam();
    o.mesh_voxel_m = 0.004;
    o.unobserved_free = unobserved_free;
    return extractGeometry(field, kCamera, poses, GridSpec::covering(ws_.min(), ws_.max(), 0.005),
                           ws_, o);
  }
  const Eigen::AlignedBox3d ws_{Eigen::Vector3d(0.3, -0.1, 0.0), Eigen::Vector3d(0.7, 0.1, 0.15)};
};

TEST_P(HiddenBox, UnseenSpaceIsOccupiedByDefault) {
  const ExtractionResult r = run(false);
  EXPECT_GT(r.unobserved_voxels, 0);
  for (double x : {0.56, 0.6, 0.65})
    for (double z : {0.03, 0.06, 0.1}) {
      EXPECT_LT(r.esdf.sample(Eigen::Vector3d(x, 0.0, z)), 0.f) << x << " " << z;
    }
  // In front of the wall the cameras saw free space.
  EXPECT_GT(r.esdf.sample(Eigen::Vector3d(0.4, 0.0, 0.06)), 0.05f);
}

TEST_P(HiddenBox, UnseenSpaceIsFreeWhenAsked) {
  const ExtractionResult r = run(true);
  // The density rule skips the visibility pass when unseen space is free; the depth rule still
  // counts what no camera saw past.
  if (GetParam() == SurfaceSource::kDensity)
    EXPECT_EQ(r.unobserved_voxels, 0);
  else
    EXPECT_GT(r.unobserved_voxels, 0);
  EXPECT_GT(r.esdf.sample(Eigen::Vector3d(0.6, 0.0, 0.06)), 0.03f);
  EXPECT_LT(r.esdf.sample(Eigen::Vector3d(0.51, 0.0, 0.06)), 0.f);  // inside the wall
}

INSTANTIATE_TEST_SUITE_P(Surfaces, HiddenBox,
                         ::testing::Values(SurfaceSource::kDensity, SurfaceSource::kDepth),
                         [](const ::testing::TestParamInfo<SurfaceSource>& i) {
                           return i.param == SurfaceSource::kDepth ? "depth" : "density";
                         });

TEST(Ply, WrittenMeshReadsBackThroughAssimp) {
  Mesh m;
  m.vertices = {{0, 0, 0}, {1, 0, 0}, {0, 1, 0}, {0, 0, 1}};
  m.triangles = {{0, 2, 1}, {0, 1, 3}, {0, 3, 2}, {1, 2, 3}};
  const auto path = std::filesystem::temp_directory_path() / "ngpmpc_tetra.ply";
  writePly(path, m);
  const auto back = sim::loadMeshFile(path, 1.0);
  EXPECT_EQ(back.triangles.size(), 4u);
  EXPECT_EQ(back.vertices.size(), 4u);
  EXPECT_DOUBLE_EQ(openEdgeShare(m, Eigen::AlignedBox3d(Eigen::Vector3d::Constant(-1),
                                                        Eigen::Vector3d::Constant(2))),
                   0.0);
  m.triangles.pop_back();  // three of the six edges now have one triangle each
  EXPECT_DOUBLE_EQ(openEdgeShare(m, Eigen::AlignedBox3d(Eigen::Vector3d::Constant(-1),
                                                        Eigen::Vector3d::Constant(2))),
                   0.5);
}

}  // namespace
}  // namespace ngpmpc::recon
