// The extraction's parameter table: the one place each tunable is declared.
#include <gtest/gtest.h>

#include <set>

#include "ngpmpc/recon/extraction_options.h"

namespace ngpmpc::recon {
namespace {

TEST(ExtractionParameters, DefaultsLieInTheirRanges) {
  const ExtractionOptions defaults;
  EXPECT_EQ(validateParameters(extractionParameters(), defaults), "");
  EXPECT_NO_THROW(validate(defaults));
}

TEST(ExtractionParameters, NamesAndFlagsAreUniqueAndEveryEntryIsDocumented) {
  std::set<std::string> names, flags;
  for (const auto& p : extractionParameters()) {
    EXPECT_TRUE(names.insert(p.name).second) << p.name;
    EXPECT_TRUE(flags.insert(p.flag).second) << p.flag;
    EXPECT_EQ(std::string(p.flag).rfind("--", 0), 0u) << p.flag;
    EXPECT_GT(std::string(p.meaning).size(), 10u) << p.name;
  }
  // One entry per member of ExtractionOptions (24 today): a member added without its entry
  // changes this count's meaning, so the two are updated together.
  EXPECT_EQ(names.size(), 24u);
}

TEST(ExtractionParameters, ValidationNamesTheFieldAndItsRange) {
  ExtractionOptions o;
  o.haze_radius_m = 0.2;
  o.carve_views = 0;
  try {
    validate(o);
    FAIL() << "out-of-range options were accepted";
  } catch (const std::invalid_argument& e) {
    const std::string what = e.what();
    EXPECT_NE(what.find("haze_radius_m must be in [0, 0.05] m, got 0.2"), std::string::npos)
        << what;
    EXPECT_NE(what.find("carve_views must be in [1, 16], got 0"), std::string::npos) << what;
  }
  o = {};
  o.surface_offset_m = std::nan("");
  EXPECT_THROW(validate(o), std::invalid_argument);
}

TEST(ExtractionParameters, SetByNameChecksKindAndRange) {
  const auto table = extractionParameters();
  ExtractionOptions o;
  setParameter(table, o, "roof_fill_density", "10");
  EXPECT_EQ(o.roof_fill_density, 10);
  setParameter(table, o, "surface", "depth");
  EXPECT_EQ(o.surface, SurfaceSource::kDepth);
  setParameter(table, o, "unobserved", "free");
  EXPECT_TRUE(o.unobserved_free);
  setParameter(table, o, "carve_floaters", "false");
  EXPECT_FALSE(o.carve_floaters);
  setParameter(table, o, "carve_views", "4");
  EXPECT_EQ(o.carve_views, 4);
  EXPECT_THROW(setParameter(table, o, "carve_views", "2.5"), std::invalid_argument);
  EXPECT_THROW(setParameter(table, o, "carve_views", "99"), std::invalid_argument);
  EXPECT_THROW(setParameter(table, o, "roof_fill_density", "7/m"), std::invalid_argument);
  EXPECT_THROW(setParameter(table, o, "surface", "mesh"), std::invalid_argument);
  try {
    setParameter(table, o, "roof_fill", "7");
    FAIL();
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("roof_fill_density"), std::string::npos) << e.what();
  }
}

TEST(ExtractionParameters, JsonHoldsEveryParameterByName) {
  ExtractionOptions o;
  o.surface = SurfaceSource::kDepth;
  const nlohmann::json j = parametersToJson(extractionParameters(), o);
  EXPECT_EQ(j.size(), extractionParameters().size());
  EXPECT_EQ(j["surface"], "depth");
  EXPECT_EQ(j["unobserved"], "occupied");
  EXPECT_EQ(double(j["density_threshold"]), ExtractionOptions{}.density_threshold);
  EXPECT_EQ(int(j["carve_views"]), 3);
  EXPECT_EQ(bool(j["carve_floaters"]), true);
}

}  // namespace
}  // namespace ngpmpc::recon
