#include <catch2/catch.hpp>

#include "fixtures.hpp"
#include "pb4u/atomic_file.hpp"
#include "pb4u/error.hpp"
#include "pb4u/mesh.hpp"

using namespace pb4u;

namespace {
std::string read_all(const std::filesystem::path& p) {
    std::ifstream in(p);
    return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}
size_t files_in(const std::filesystem::path& dir) {
    return static_cast<size_t>(std::distance(std::filesystem::directory_iterator(dir), {}));
}
}  // namespace

TEST_CASE("an output file is written whole or not at all", "[io][atomic]") {
    const auto dir = test::temp_dir("atomic");
    const auto target = dir / "out.txt";
    test::write_text(target, "old");
    {
        AtomicFile file(target);
        file.stream() << "half";
        // destroyed without commit: as if an exception left the writer
    }
    CHECK(read_all(target) == "old");
    CHECK(files_in(dir) == 1);
    {
        AtomicFile file(target);
        file.stream() << "new";
        file.commit();
    }
    CHECK(read_all(target) == "new");
    CHECK(files_in(dir) == 1);
}

TEST_CASE("writing into a missing folder is an error, not a crash", "[io][atomic][errors]") {
    const auto dir = test::temp_dir("atomic_missing");
    MatX3 v(3, 3);
    v << 0, 0, 0, 1, 0, 0, 0, 1, 0;
    MatX3i f(1, 3);
    f << 0, 1, 2;
    CHECK_THROWS_WITH(save_obj(dir / "no" / "such.obj", v, f), Catch::Matchers::Contains("does not exist"));
}
