#include "pipeline/error.hpp"

namespace vx {

void checkFailed(const char* expr, const char* file, int line)
{
    throw Error(std::string("internal check failed: ") + expr + " at " + file + ":" + std::to_string(line));
}

} // namespace vx
