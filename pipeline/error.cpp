#include "pipeline/error.hpp"

#include <charconv>

namespace vx {

void checkFailed(const char* expr, const char* file, int line)
{
    throw Error(std::string("internal check failed: ") + expr + " at " + file + ":" + std::to_string(line));
}

std::string printableText(std::string_view text)
{
    // Found by tests/fuzz cli_args: option values were quoted raw, newlines and all.
    constexpr std::size_t kShown = 60;
    std::string out(text.substr(0, kShown));
    for (char& c : out) {
        if (static_cast<unsigned char>(c) < 0x20 || c == 0x7f) {
            c = '?';
        }
    }
    return text.size() > kShown ? out + "..." : out;
}

namespace {

template <class T>
std::string shortestText(T v)
{
    char buf[64];
    const auto [end, ec] = std::to_chars(buf, buf + sizeof buf, v);
    return ec == std::errc() ? std::string(buf, end) : std::to_string(v); // (64 characters hold any float or double)
}

} // namespace

std::string numberText(double v) { return shortestText(v); }
std::string numberText(float v) { return shortestText(v); }

} // namespace vx
