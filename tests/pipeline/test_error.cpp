// The one-line message helpers of pipeline/error.hpp.
#include <cmath>
#include <limits>
#include <string>

#include <doctest/doctest.h>

#include "pipeline/error.hpp"

using vx::numberText;

TEST_CASE("numberText reads back as the same value and tells neighbouring floats apart")
{
    //! Messages that compare two values (data against statistics) must never print them alike.
    const float top = 0.98865217f;
    const float below = std::nextafter(top, 0.0f);
    CHECK(numberText(top) != numberText(below));
    CHECK(std::stof(numberText(top)) == top);
    CHECK(std::stof(numberText(below)) == below);
    CHECK(numberText(0.1f) == "0.1"); // a float prints as itself, not as the double it widens to
    CHECK(numberText(0.1) == "0.1");
    CHECK(numberText(double(0.1f)) == "0.10000000149011612");
    CHECK(numberText(1e-45) == "1e-45");
    CHECK(numberText(std::numeric_limits<float>::denorm_min()) == "1e-45");
    CHECK(numberText(-0.0) == "-0");
    CHECK(numberText(std::numeric_limits<double>::infinity()) == "inf");
    CHECK(numberText(1e100) == "1e+100");
}
