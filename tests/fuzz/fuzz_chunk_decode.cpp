// Fuzz target: chunk decoding (storage::decodeChunk) of arbitrary bytes through any pipeline of
// zstd, deflate and shuffle, with any filter mask, shuffle parameter and expected size, as a
// crafted HDF5 file can declare them. Also: shuffle/unshuffle and zstd round trips.
#include <fuzzer/FuzzedDataProvider.h>

#include <cstdint>
#include <cstring>
#include <vector>

#include "storage/codec.hpp"
#include "tests/fuzz/fuzz_util.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size)
{
    using namespace vx::storage;
    FuzzedDataProvider in(data, size);
    std::vector<FilterStep> pipeline(in.ConsumeIntegralInRange<std::size_t>(0, 4));
    for (FilterStep& s : pipeline) {
        static constexpr unsigned kIds[] = {kFilterDeflate, kFilterShuffle, kFilterZstd, kFilterFletcher32};
        s.id = kIds[in.ConsumeIntegralInRange(0, 3)];
        s.params.resize(in.ConsumeIntegralInRange<std::size_t>(0, 2));
        for (unsigned& p : s.params) p = in.ConsumeBool() ? in.ConsumeIntegralInRange(0u, 9u) : in.ConsumeIntegral<unsigned>();
    }
    const std::uint32_t mask = in.ConsumeBool() ? 0 : in.ConsumeIntegral<std::uint32_t>();
    const std::size_t elementSize = in.ConsumeIntegralInRange<std::size_t>(0, 9);
    // Chunk sizes come from the (checked) chunk shape; they are bounded here only so that the
    // fuzzer's own memory limit is not what fails.
    const std::size_t expected = in.ConsumeIntegralInRange<std::size_t>(0, std::size_t(1) << 22);
    const std::vector<std::uint8_t> rest = in.ConsumeRemainingBytes<std::uint8_t>();
    const std::span<const std::byte> raw(reinterpret_cast<const std::byte*>(rest.data()), rest.size());

    std::vector<std::byte> out;
    vx::fuzz::expectOnlyInputErrors([&] {
        decodeChunk(raw, pipeline, mask, elementSize, expected, out);
        VX_FUZZ_EXPECT(out.size() == expected);
    });

    // Round trips on the same bytes: shuffle is a permutation; zstd decodes what it encodes.
    std::vector<std::byte> shuffled(raw.size()), back(raw.size());
    shuffleBytes(raw, elementSize, shuffled);
    unshuffleBytes(shuffled, elementSize, back);
    VX_FUZZ_EXPECT(raw.empty() || std::memcmp(back.data(), raw.data(), raw.size()) == 0);
    if (raw.size() <= (1u << 16)) {
        std::vector<std::byte> frame, decoded;
        zstdCompress(raw, 1, frame);
        const FilterStep zstd{kFilterZstd, {}};
        decodeChunk(frame, std::span<const FilterStep>(&zstd, 1), 0, 1, raw.size(), decoded);
        VX_FUZZ_EXPECT(decoded.size() == raw.size() && (raw.empty() || std::memcmp(decoded.data(), raw.data(), raw.size()) == 0));
    }
    return 0;
}
