#include <catch2/catch.hpp>

#include "pb4u/error.hpp"
#include "pb4u/threads.hpp"

TEST_CASE("one thread setting for the library", "[threads]") {
    const int before = pb4u::num_threads();
    CHECK(before >= 1);
    pb4u::set_num_threads(3);
    CHECK(pb4u::num_threads() == 3);
    CHECK_THROWS_AS(pb4u::set_num_threads(0), pb4u::Error);
    CHECK(pb4u::num_threads() == 3);
    pb4u::set_num_threads(before);
}
