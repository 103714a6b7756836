#include <catch2/catch.hpp>

#include <fstream>
#include <iterator>

#include "fixtures.hpp"
#include "pb4u/error.hpp"
#include "pb4u/weights.hpp"

using namespace pb4u;
using Catch::Matchers::Contains;

TEST_CASE("the shipped tiny weight file loads and matches its architecture", "[weights]") {
    const auto path = std::filesystem::path(__FILE__).parent_path().parent_path() / "data" / "tiny_weights.h5";
    const Weights w = load_weights(path);
    CHECK(w.config.latent == 8);
    CHECK(w.config.mgn_layers == 1);
    CHECK(w.config.propagation == Propagation::Gated);
    const auto expected = expected_tensors(w.config);
    CHECK(w.tensors.size() == expected.size());
    Index parameters = 0;
    for (const auto& [name, t] : w.tensors) parameters += t.size();
    CHECK(parameters == 1811);  // as the exporter printed
    CHECK(w.tensor("decoder.2.weight").shape == std::vector<Index>{3, 8});
    CHECK(w.node.mean.size() == kNodeFeatures);
    CHECK_THROWS_WITH(w.tensor("nope"), Contains("no tensor 'nope'"));
}

TEST_CASE("a weight file of parametrisation 2 loads with its wider inputs", "[weights]") {
    // tests/data/tiny_weights_v2.h5: python -m pb4u.export --random --out tests/data/tiny_weights_v2.h5
    //     --latent 8 --mgn-layers 1 --seed 2
    const auto data = std::filesystem::path(__FILE__).parent_path().parent_path() / "data";
    const Weights w = load_weights(data / "tiny_weights_v2.h5");
    CHECK(w.format_version == 2);
    CHECK(w.config.parametrisation == 2);
    CHECK(w.config.output_scale == Approx(0.01));
    CHECK(w.node.mean.size() == kNodeFeatures2);
    CHECK(w.edge.mean.size() == kEdgeFeatures2);
    CHECK(w.world.mean.size() == kWorldFeatures2);
    CHECK(w.tensor("node_encoder.0.weight").shape == std::vector<Index>{8, kNodeFeatures2});
    CHECK(w.tensor("edge_encoder.0.weight").shape == std::vector<Index>{8, kEdgeFeatures2});
    const Weights old = load_weights(data / "tiny_weights.h5");
    CHECK(old.format_version == 1);
    CHECK(old.config.parametrisation == 1);
    ModelConfig unknown;
    unknown.parametrisation = 3;
    CHECK_THROWS_WITH(feature_widths(unknown), Contains("Unknown model parametrisation 3"));
}

TEST_CASE("bad weight files get a sentence", "[weights][errors]") {
    const auto dir = test::temp_dir("weights");
    CHECK_THROWS_WITH(load_weights(dir / "missing.h5"), Contains("does not exist"));
    CHECK_THROWS_WITH(load_weights(test::write_text(dir / "text.h5", "not hdf5")), Contains("not an HDF5"));
    // the HDF5 content of a good file without its seal: refused before libhdf5 parses it
    std::ifstream in(std::filesystem::path(__FILE__).parent_path().parent_path() / "data" / "tiny_weights.h5", std::ios::binary);
    const std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    REQUIRE(bytes.size() > 512);
    std::ofstream(dir / "unsealed.h5", std::ios::binary) << bytes.substr(512);
    CHECK_THROWS_WITH(load_weights(dir / "unsealed.h5"), Contains("has no pb4u seal"));
    CHECK_THROWS_WITH(load_weights(test::write_text(dir / "seal.h5", "pb4u-sealed-weights crc32 zzzzzzzz length 3\n")),
                      Contains("damaged seal"));
}
