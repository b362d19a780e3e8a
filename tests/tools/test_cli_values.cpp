// The CLI's option values (tools/cli_values.hpp): each parser's accepted and refused text, and
// what CLI11 makes of them as the subcommands register them: typed values, or one line that
// names the option.
#include <doctest/doctest.h>

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "tools/cli_values.hpp"

using namespace vx;
using storage::DType;
using storage::Index3;
using storage::Vec3d;

namespace {

/// The error CLI11 raises for `name=text` on an app with only that option, or "" if it parses.
template <class Add> std::string parseError(const std::string& name, const std::string& text, Add&& add)
{
    CLI::App app{"test", "voxstream"};
    add(&app);
    std::vector<std::string> args{name + "=" + text};
    try {
        app.parse(args);
    } catch (const CLI::ParseError& e) {
        return e.what();
    }
    return {};
}

template <class T> void checkRefused(const cli::Parsed<T>& p, const std::vector<std::string>& parts)
{
    CHECK_FALSE(p.value.has_value());
    for (const std::string& s : parts) CHECK_MESSAGE(p.error.find(s) != std::string::npos, p.error, " lacks ", s);
}

} // namespace

TEST_CASE("X,Y,Z sizes: three integers in [1, 2^31], comma- or x-separated")
{
    //! --dims as every subcommand takes it.
    CHECK(*cli::parseIndex3("100,37,25").value == Index3{100, 37, 25});
    CHECK(*cli::parseIndex3("64x64X256").value == Index3{64, 64, 256});
    CHECK(*cli::parseIndex3(" 1, 2 ,3 ").value == Index3{1, 2, 3});
    CHECK(*cli::parseIndex3("2147483648,1,1").value == Index3{std::int64_t(1) << 31, 1, 1});
    checkRefused(cli::parseIndex3("64,64"), {"'64,64'", "three integers"});
    checkRefused(cli::parseIndex3("64,64,64,64"), {"three integers"});
    checkRefused(cli::parseIndex3("64,0,64"), {">= 1"});
    checkRefused(cli::parseIndex3("64,64,2147483649"), {"2^31"});
    checkRefused(cli::parseIndex3("64,1.5,64"), {"'1.5' is not an integer"});
    checkRefused(cli::parseIndex3(""), {"three integers"});
    checkRefused(cli::parseIndex3("1,1,99999999999999999999"), {"not an integer"});
}

TEST_CASE("X,Y,Z vectors: three finite numbers inside the given bounds")
{
    //! --spacing, --origin and --background differ only in their bounds.
    CHECK(*cli::parseVec3("0.5,1,2e1", 1e-100, 1e100).value == Vec3d{0.5, 1, 20});
    CHECK(*cli::parseVec3("-1e100,+0,1e100", -1e100, 1e100).value == Vec3d{-1e100, 0, 1e100});
    checkRefused(cli::parseVec3("1,-1,1", 1e-100, 1e100), {"'1,-1,1'", "[1e-100, 1e100]"});
    checkRefused(cli::parseVec3("1,1e-101,1", 1e-100, 1e100), {"[1e-100, 1e100]"});
    checkRefused(cli::parseVec3("0,0,1.5", 0, 1), {"[0, 1]"});
    checkRefused(cli::parseVec3("inf,0,0", -1, 1), {"'inf' is not a finite number"});
    checkRefused(cli::parseVec3("nan,0,0", -1, 1), {"'nan' is not a finite number"});
    checkRefused(cli::parseVec3("1,1", -1, 1), {"three numbers"});
    checkRefused(cli::parseVec3("1,,1", -1, 1), {"'' is not a finite number"});
    // Quoted printably, on one line, whatever the bytes.
    checkRefused(cli::parseVec3("1\n,2", -1, 1), {"'1?,2'"});
}

TEST_CASE("LO,HI ranges: two finite numbers within float's range")
{
    //! --tf-range becomes float32 tables, where 1e39 would be an infinity.
    const auto r = cli::parseRange("-1.5,2e3");
    REQUIRE(r.value);
    CHECK(r.value->first == -1.5);
    CHECK(r.value->second == 2000);
    checkRefused(cli::parseRange("1"), {"expected 2 comma-separated numbers", "'1'"});
    checkRefused(cli::parseRange("nan,1"), {"'nan' is not a finite number"});
    checkRefused(cli::parseRange("-1e308,1e308"), {"'-1e308' is out of range"});
    checkRefused(cli::parseRange("0,3.5e38"), {"'3.5e38'"});
}

TEST_CASE("byte sizes: a number and an optional K/M/G/T unit of powers of 1024")
{
    //! --memory, --batch, --gpu-memory.
    CHECK(*cli::parseBytes("1073741824").value == 1073741824u);
    CHECK(*cli::parseBytes("0").value == 0u);
    CHECK(*cli::parseBytes("512M").value == 512u << 20);
    CHECK(*cli::parseBytes("1.5G").value == 3u << 29);
    CHECK(*cli::parseBytes("64KiB").value == 64u << 10);
    CHECK(*cli::parseBytes("2tb").value == std::uint64_t(2) << 40);
    checkRefused(cli::parseBytes("-1"), {"'-1'", "not a size"});
    checkRefused(cli::parseBytes("lots"), {"not a size"});
    checkRefused(cli::parseBytes(""), {"not a size"});
    checkRefused(cli::parseBytes("5Q"), {"unknown unit"});
    checkRefused(cli::parseBytes("1e30"), {"too large"});
    checkRefused(cli::parseBytes("nan"), {"not a size"});
}

TEST_CASE("auto or an integer level: auto is -1, anything else an integer in the range")
{
    //! --lod 0..64 and brick --levels 1..64; a double is refused, not truncated.
    CHECK(*cli::parseAutoOrInt("auto", 0, 64).value == -1);
    CHECK(*cli::parseAutoOrInt("0", 0, 64).value == 0);
    CHECK(*cli::parseAutoOrInt("64", 0, 64).value == 64);
    for (const char* bad : {"-1", "65", "2.5", "1e10", "99999999999", "", "Auto"})
        checkRefused(cli::parseAutoOrInt(bad, 0, 64), {"neither auto nor an integer in [0, 64]"});
    checkRefused(cli::parseAutoOrInt("0", 1, 64), {"[1, 64]"});
}

TEST_CASE("registered options fail the command line with one line naming the option")
{
    //! What main prints (exit 2) comes from here: the option, the text and why.
    std::optional<Index3> dims;
    const auto addDims = [&](CLI::App* a) { cli::addParsed(a, "--dims", dims, cli::parseIndex3, ""); };
    CHECK(parseError("--dims", "4,5,6", addDims).empty());
    REQUIRE(dims);
    CHECK(*dims == Index3{4, 5, 6});
    CHECK(parseError("--dims", "4,5", addDims) == "--dims: '4,5': need three integers X,Y,Z");

    std::uint64_t bytes = 7;
    const auto addBytes = [&](CLI::App* a) { cli::addParsed(a, "--memory", bytes, cli::parseBytes, ""); };
    CHECK(parseError("--memory", "2K", addBytes).empty());
    CHECK(bytes == 2048);
    CHECK(parseError("--memory", "-1", addBytes) == "--memory: '-1': not a size");
    CHECK(bytes == 2048);
}

TEST_CASE("enum-like options take their names only and hand over the value")
{
    //! CLI::IsMember for the message, CLI::Transformer for the value; the value's number is no name.
    enum class Kind { A, B };
    const cli::Names<Kind> names{{"alpha", Kind::A}, {"beta", Kind::B}};
    Kind kind = Kind::A;
    const auto add = [&](CLI::App* a) { cli::addChoice(a, "--kind", kind, names, ""); };
    CHECK(parseError("--kind", "beta", add).empty());
    CHECK(kind == Kind::B);
    CHECK(parseError("--kind", "gamma", add) == "--kind: gamma not in {alpha,beta}");
    CHECK(!parseError("--kind", "1", add).empty());
    CHECK(cli::nameOf(names, Kind::B) == "beta");

    // --dtype: our names, and numpy's through the parser sidecars use.
    std::optional<DType> dtype;
    const auto addDtype = [&](CLI::App* a) { cli::addChoice(a, "--dtype", dtype, cli::dtypeNames(), "", cli::canonicalDType); };
    CHECK(parseError("--dtype", "u16", addDtype).empty());
    CHECK(dtype == DType::U16);
    CHECK(parseError("--dtype", "float64", addDtype).empty());
    CHECK(dtype == DType::F64);
    CHECK(parseError("--dtype", "f16", addDtype) == "--dtype: f16 not in {u8,i8,u16,i16,u32,i32,f32,f64}");
    const cli::Names<DType> makeTypes{{"u8", DType::U8}, {"u16", DType::U16}, {"f32", DType::F32}};
    const auto addMake = [&](CLI::App* a) { cli::addChoice(a, "--dtype", dtype, makeTypes, "", cli::canonicalDType); };
    CHECK(parseError("--dtype", "uint8", addMake).empty());
    CHECK(dtype == DType::U8);
    CHECK(parseError("--dtype", "i16", addMake) == "--dtype: i16 not in {u8,u16,f32}");
}
