#pragma once
/// The one exception type of libpb4u: its message is a sentence meant for the user.
#include <sstream>
#include <stdexcept>
#include <string>

namespace pb4u {

class Error : public std::runtime_error {
public:
    explicit Error(const std::string& message) : std::runtime_error(message) {}
};

namespace detail {
template <typename... Parts>
std::string concat(const Parts&... parts) {
    std::ostringstream out;
    (out << ... << parts);
    return out.str();
}
}  // namespace detail

/// Throws pb4u::Error with the concatenated message parts.
template <typename... Parts>
[[noreturn]] void fail(const Parts&... parts) {
    throw Error(detail::concat(parts...));
}

}  // namespace pb4u

/// Checked at every boundary (files, weights, scenes, API arguments), also in release builds.
#define PB4U_CHECK(condition, ...)          \
    do {                                    \
        if (!(condition)) {                 \
            ::pb4u::fail(__VA_ARGS__);      \
        }                                   \
    } while (false)
