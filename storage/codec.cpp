/// @file storage/codec.cpp
/// @brief zstd, deflate, shuffle and fletcher32 as HDF5 filters 32015, 1, 2 and 3 lay them
///        out. Host only.
///
/// Error tier (STYLE.md habit 4): bytes that do not decode are the file's fault, so they
/// throw vx::InputError("corrupt chunk: ..."); a library that cannot get memory or a context
/// throws vx::Error; calling with overlapping buffers or an undecodable pipeline is a caller
/// bug caught by VX_CHECK. zstd and zlib calls go through the small checked helpers below
/// (habit 5); their contexts are thread_local so parallel decode tasks never share one.

#include "storage/codec.hpp"

#include <zlib.h>
#include <zstd.h>

#include <algorithm>
#include <array>
#include <climits>
#include <cstring>
#include <limits>
#include <string>

#include "pipeline/error.hpp"

namespace vx::storage {
namespace {

/// HDF5 chunks are smaller than 4 GiB (its chunk size field is 32 bits); an intermediate
/// result larger than that cannot be a real chunk.
constexpr std::size_t kMaxChunkBytes = 0xFFFFFFFFull;
/// Scratch buffers above this are released after each decode, so one huge foreign chunk
/// does not pin its size in every worker thread for the life of the process.
constexpr std::size_t kKeepScratchBytes = std::size_t{16} << 20;
/// HDF5 pipelines hold at most 32 filters (H5Z_MAX_NFILTERS), one mask bit each.
constexpr std::size_t kMaxFilters = 32;

[[noreturn]] void corrupt(const std::string& what) { throw InputError("corrupt chunk: " + what); }

std::string sizeText(std::size_t n) { return std::to_string(n) + (n == 1 ? " byte" : " bytes"); }

bool overlaps(const std::byte* a, std::size_t na, const std::byte* b, std::size_t nb) noexcept
{
    if (na == 0 || nb == 0) {
        return false;
    }
    const auto pa = reinterpret_cast<std::uintptr_t>(a);
    const auto pb = reinterpret_cast<std::uintptr_t>(b);
    return pa < pb + nb && pb < pa + na;
}

// ---- zstd: thread_local contexts (creating one per 1 MiB chunk costs as much as decoding it) ----

struct ZstdDContext {
    ZSTD_DCtx* ctx = ZSTD_createDCtx();
    ZstdDContext() = default;
    ZstdDContext(const ZstdDContext&) = delete;
    ZstdDContext& operator=(const ZstdDContext&) = delete;
    ~ZstdDContext() { ZSTD_freeDCtx(ctx); } // returns an error only for a null/in-use context
};

struct ZstdCContext {
    ZSTD_CCtx* ctx = ZSTD_createCCtx();
    ZstdCContext() = default;
    ZstdCContext(const ZstdCContext&) = delete;
    ZstdCContext& operator=(const ZstdCContext&) = delete;
    ~ZstdCContext() { ZSTD_freeCCtx(ctx); }
};

ZSTD_DCtx* threadDContext()
{
    thread_local ZstdDContext holder;
    if (holder.ctx == nullptr) {
        throw Error("zstd: ZSTD_createDCtx failed (out of memory)");
    }
    return holder.ctx;
}

ZSTD_CCtx* threadCContext()
{
    thread_local ZstdCContext holder;
    if (holder.ctx == nullptr) {
        throw Error("zstd: ZSTD_createCCtx failed (out of memory)");
    }
    return holder.ctx;
}

/// Checked ZSTD_* result: the value, or InputError("corrupt chunk: zstd: <name>").
std::size_t zstdChecked(std::size_t rc)
{
    if (ZSTD_isError(rc)) {
        corrupt(std::string("zstd: ") + ZSTD_getErrorName(rc));
    }
    return rc;
}

/// Decodes the zstd frame(s) in `in` into exactly dst.size() bytes.
void zstdDecodeExact(std::span<const std::byte> in, std::span<std::byte> dst)
{
    const unsigned long long content = ZSTD_getFrameContentSize(in.data(), in.size());
    if (content == ZSTD_CONTENTSIZE_ERROR) {
        corrupt("zstd: not a zstd frame (or shorter than its header)");
    }
    // One frame that says how big it is: a mismatch is known before decoding anything.
    if (content != ZSTD_CONTENTSIZE_UNKNOWN && ZSTD_findFrameCompressedSize(in.data(), in.size()) == in.size() &&
        content != dst.size()) {
        corrupt("zstd: frame holds " + std::to_string(content) + " bytes, expected " + sizeText(dst.size()));
    }
    const std::size_t n =
        zstdChecked(ZSTD_decompressDCtx(threadDContext(), dst.data(), dst.size(), in.data(), in.size()));
    if (n != dst.size()) {
        corrupt("zstd: decoded " + sizeText(n) + ", expected " + sizeText(dst.size()));
    }
}

/// Decodes zstd frame(s) of a size not known in advance into dst; returns the size.
std::size_t zstdDecodeAny(std::span<const std::byte> in, std::vector<std::byte>& dst)
{
    const unsigned long long content = ZSTD_getFrameContentSize(in.data(), in.size());
    if (content == ZSTD_CONTENTSIZE_ERROR) {
        corrupt("zstd: not a zstd frame (or shorter than its header)");
    }
    if (content != ZSTD_CONTENTSIZE_UNKNOWN && ZSTD_findFrameCompressedSize(in.data(), in.size()) == in.size()) {
        if (content > kMaxChunkBytes) {
            corrupt("zstd: frame claims " + std::to_string(content) + " bytes");
        }
        const auto n = static_cast<std::size_t>(content);
        if (dst.size() < n) {
            dst.resize(n);
        }
        zstdDecodeExact(in, {dst.data(), n});
        return n;
    }
    // Unknown content size, or several frames: stream into a growing buffer.
    ZSTD_DCtx* ctx = threadDContext();
    zstdChecked(ZSTD_DCtx_reset(ctx, ZSTD_reset_session_only));
    if (dst.size() < ZSTD_DStreamOutSize()) {
        dst.resize(std::max(ZSTD_DStreamOutSize(), std::min(in.size() * 4, kMaxChunkBytes)));
    }
    ZSTD_inBuffer input{in.data(), in.size(), 0};
    std::size_t produced = 0;
    std::size_t pending = 1; // ZSTD_decompressStream's hint: 0 once a frame is complete
    while (input.pos < input.size || pending != 0) {
        if (produced == dst.size()) {
            if (dst.size() >= kMaxChunkBytes) {
                corrupt("zstd: decodes to more than " + sizeText(kMaxChunkBytes));
            }
            dst.resize(std::min(dst.size() * 2, kMaxChunkBytes));
        }
        ZSTD_outBuffer output{dst.data(), dst.size(), produced};
        pending = zstdChecked(ZSTD_decompressStream(ctx, &output, &input));
        const bool outputFull = output.pos == output.size;
        produced = output.pos;
        if (input.pos == input.size && pending != 0 && !outputFull) {
            corrupt("zstd: truncated frame");
        }
    }
    return produced;
}

// ---- deflate (zlib format, as HDF5's H5Z_filter_deflate writes with compress2) ----

struct Inflater {
    z_stream stream{};
    bool ready = false;
    Inflater() = default;
    Inflater(const Inflater&) = delete;
    Inflater& operator=(const Inflater&) = delete;
    ~Inflater()
    {
        if (ready) {
            inflateEnd(&stream); // fails only for an inconsistent stream state; nothing to do then
        }
    }
};

/// The calling thread's inflate stream, reset for a new zlib stream over `in`.
z_stream& threadInflater(std::span<const std::byte> in)
{
    thread_local Inflater holder;
    z_stream& s = holder.stream;
    if (in.size() > std::numeric_limits<uInt>::max()) {
        corrupt("deflate: " + sizeText(in.size()) + " of input is larger than any chunk");
    }
    s.next_in = reinterpret_cast<Bytef*>(const_cast<std::byte*>(in.data())); // zlib's API is not const
    s.avail_in = static_cast<uInt>(in.size());
    if (!holder.ready) {
        s.zalloc = Z_NULL;
        s.zfree = Z_NULL;
        s.opaque = Z_NULL;
        const int rc = inflateInit(&s);
        if (rc != Z_OK) {
            throw Error(std::string("zlib: inflateInit failed: ") + zError(rc));
        }
        holder.ready = true;
    } else if (const int rc = inflateReset(&s); rc != Z_OK) {
        throw Error(std::string("zlib: inflateReset failed: ") + zError(rc));
    }
    return s;
}

[[noreturn]] void inflateFailed(const z_stream& s, int rc)
{
    if (rc == Z_MEM_ERROR) {
        throw Error("zlib: inflate: out of memory");
    }
    corrupt(std::string("deflate: ") + (s.msg != nullptr ? s.msg : zError(rc)));
}

/// Inflates `in` into exactly dst.size() bytes. Bytes after the end of the zlib stream are
/// ignored, as HDF5's deflate filter ignores them.
void inflateExact(std::span<const std::byte> in, std::span<std::byte> dst)
{
    z_stream& s = threadInflater(in);
    s.next_out = reinterpret_cast<Bytef*>(dst.data());
    s.avail_out = static_cast<uInt>(dst.size()); // dst.size() <= kMaxChunkBytes, checked by the caller
    const int rc = inflate(&s, Z_FINISH);
    if (rc == Z_STREAM_END) {
        if (s.total_out != dst.size()) {
            corrupt("deflate: inflated " + sizeText(s.total_out) + ", expected " + sizeText(dst.size()));
        }
        return;
    }
    if (rc != Z_OK && rc != Z_BUF_ERROR) {
        inflateFailed(s, rc);
    }
    if (s.avail_in == 0) {
        corrupt("deflate: truncated stream (" + sizeText(s.total_out) + " of " + sizeText(dst.size()) + ")");
    }
    corrupt("deflate: inflates to more than the expected " + sizeText(dst.size()));
}

/// Inflates `in` (any output size) into dst; returns the size.
std::size_t inflateAny(std::span<const std::byte> in, std::vector<std::byte>& dst)
{
    z_stream& s = threadInflater(in);
    if (dst.size() < 4 * in.size() + 4096) {
        dst.resize(std::min(4 * in.size() + 4096, kMaxChunkBytes));
    }
    std::size_t produced = 0;
    for (;;) {
        if (produced == dst.size()) {
            if (dst.size() >= kMaxChunkBytes) {
                corrupt("deflate: inflates to more than " + sizeText(kMaxChunkBytes));
            }
            dst.resize(std::min(dst.size() * 2, kMaxChunkBytes));
        }
        s.next_out = reinterpret_cast<Bytef*>(dst.data() + produced);
        s.avail_out = static_cast<uInt>(dst.size() - produced);
        const int rc = inflate(&s, Z_NO_FLUSH);
        produced = dst.size() - s.avail_out;
        if (rc == Z_STREAM_END) {
            return produced;
        }
        if (rc == Z_BUF_ERROR && s.avail_in == 0) {
            corrupt("deflate: truncated stream");
        }
        if (rc != Z_OK && rc != Z_BUF_ERROR) {
            inflateFailed(s, rc);
        }
    }
}

// ---- shuffle: fixed element sizes unrolled, the rest generic ----

template <std::size_t K>
void shuffleFixed(const std::byte* __restrict in, std::size_t n, std::byte* __restrict out)
{
    for (std::size_t j = 0; j < n; ++j) {
        for (std::size_t b = 0; b < K; ++b) {
            out[b * n + j] = in[j * K + b];
        }
    }
}

template <std::size_t K>
void unshuffleFixed(const std::byte* __restrict in, std::size_t n, std::byte* __restrict out)
{
    for (std::size_t j = 0; j < n; ++j) {
        for (std::size_t b = 0; b < K; ++b) {
            out[j * K + b] = in[b * n + j];
        }
    }
}

/// forward: HDF5's H5Z_filter_shuffle when writing; else its reverse. Elements of size 0 or 1,
/// or a single element, are copied (HDF5 leaves them alone).
void shuffleImpl(std::span<const std::byte> in, std::size_t elementSize, std::span<std::byte> out, bool forward)
{
    VX_CHECK(in.size() == out.size());
    VX_CHECK(!overlaps(in.data(), in.size(), out.data(), out.size()));
    const std::size_t k = std::max<std::size_t>(elementSize, 1);
    const std::size_t n = in.size() / k;
    if (k == 1 || n <= 1) {
        if (!in.empty()) {
            std::memcpy(out.data(), in.data(), in.size());
        }
        return;
    }
    const std::byte* src = in.data();
    std::byte* dst = out.data();
    switch (k) {
    case 2:
        forward ? shuffleFixed<2>(src, n, dst) : unshuffleFixed<2>(src, n, dst);
        break;
    case 4:
        forward ? shuffleFixed<4>(src, n, dst) : unshuffleFixed<4>(src, n, dst);
        break;
    case 8:
        forward ? shuffleFixed<8>(src, n, dst) : unshuffleFixed<8>(src, n, dst);
        break;
    default:
        for (std::size_t b = 0; b < k; ++b) {
            for (std::size_t j = 0; j < n; ++j) {
                if (forward) {
                    dst[b * n + j] = src[j * k + b];
                } else {
                    dst[j * k + b] = src[b * n + j];
                }
            }
        }
        break;
    }
    // The tail shorter than one element stays where it was, at the end.
    const std::size_t body = n * k;
    if (body < in.size()) {
        std::memcpy(dst + body, src + body, in.size() - body);
    }
}

/// Per-thread scratch for intermediate pipeline results; released when it grew very large.
struct Scratch {
    std::array<std::vector<std::byte>, 2> buffers;
};

Scratch& threadScratch()
{
    thread_local Scratch scratch;
    return scratch;
}

struct ScratchTrim {
    Scratch& scratch;
    ~ScratchTrim()
    {
        for (auto& b : scratch.buffers) {
            if (b.capacity() > kKeepScratchBytes) {
                std::vector<std::byte>().swap(b);
            }
        }
    }
};

/// `v` sized to hold at least n bytes (never shrunk: a reused buffer costs no memset).
std::span<std::byte> atLeast(std::vector<std::byte>& v, std::size_t n)
{
    if (v.size() < n) {
        v.resize(n);
    }
    return {v.data(), n};
}

} // namespace

std::uint32_t fletcher32(std::span<const std::byte> data) noexcept
{
    const auto* p = reinterpret_cast<const std::uint8_t*>(data.data());
    std::size_t words = data.size() / 2;
    std::uint32_t sum1 = 0, sum2 = 0;
    while (words) {
        // 360 sums are the most that cannot overflow 32 bits before folding.
        std::size_t n = words > 360 ? 360 : words;
        words -= n;
        do {
            sum1 += std::uint32_t(p[0]) << 8 | p[1];
            p += 2;
            sum2 += sum1;
        } while (--n);
        sum1 = (sum1 & 0xffff) + (sum1 >> 16);
        sum2 = (sum2 & 0xffff) + (sum2 >> 16);
    }
    if (data.size() % 2) {
        sum1 += std::uint32_t(*p) << 8;
        sum2 += sum1;
        sum1 = (sum1 & 0xffff) + (sum1 >> 16);
        sum2 = (sum2 & 0xffff) + (sum2 >> 16);
    }
    sum1 = (sum1 & 0xffff) + (sum1 >> 16);
    sum2 = (sum2 & 0xffff) + (sum2 >> 16);
    return sum2 << 16 | sum1;
}

namespace {

/// The chunk without its fletcher32 checksum, once the checksum matches (HDF5 also accepts
/// the byte-swapped value files of HDF5 1.6 carry).
std::span<const std::byte> checkedFletcher32(std::span<const std::byte> chunk)
{
    if (chunk.size() < 4) corrupt("fletcher32 chunk of " + sizeText(chunk.size()) + " has no checksum");
    const std::span<const std::byte> body = chunk.first(chunk.size() - 4);
    std::uint32_t stored = 0;
    for (int i = 3; i >= 0; --i) stored = stored << 8 | std::uint32_t(chunk[body.size() + std::size_t(i)]);
    const std::uint32_t sum = fletcher32(body);
    const std::uint32_t swapped = (sum & 0x00ff00ffu) << 8 | (sum >> 8 & 0x00ff00ffu);
    if (stored != sum && stored != swapped) corrupt("fletcher32 checksum does not match");
    return body;
}

} // namespace

bool canDecode(std::span<const FilterStep> pipeline) noexcept
{
    if (pipeline.size() > kMaxFilters) {
        return false;
    }
    return std::all_of(pipeline.begin(), pipeline.end(), [](const FilterStep& s) {
        return s.id == kFilterDeflate || s.id == kFilterShuffle || s.id == kFilterZstd || s.id == kFilterFletcher32;
    });
}

void decodeChunk(std::span<const std::byte> raw, std::span<const FilterStep> pipeline, std::uint32_t filterMask,
                 std::size_t elementSize, std::size_t expectedBytes, std::vector<std::byte>& out)
{
    if (expectedBytes > kMaxChunkBytes) { // before the resize
        corrupt("chunk of " + sizeText(expectedBytes) + " is larger than HDF5 allows");
    }
    VX_CHECK(!overlaps(raw.data(), raw.size(), out.data(), out.capacity()));
    out.resize(expectedBytes);
    decodeChunk(raw, pipeline, filterMask, elementSize, expectedBytes, std::span<std::byte>(out));
}

void decodeChunk(std::span<const std::byte> raw, std::span<const FilterStep> pipeline, std::uint32_t filterMask,
                 std::size_t elementSize, std::size_t expectedBytes, std::span<std::byte> out)
{
    VX_CHECK(canDecode(pipeline));
    VX_CHECK(out.size() == expectedBytes);
    VX_CHECK(!overlaps(raw.data(), raw.size(), out.data(), out.size()));
    if (expectedBytes > kMaxChunkBytes) {
        corrupt("chunk of " + sizeText(expectedBytes) + " is larger than HDF5 allows");
    }

    // Active steps in decode order (the reverse of the write order), masked ones dropped.
    std::array<std::size_t, kMaxFilters> order{};
    std::size_t count = 0;
    std::size_t firstCompressor = pipeline.size(); // lowest active index that changes the size
    for (std::size_t i = pipeline.size(); i-- > 0;) {
        if ((filterMask >> i) & 1u) {
            continue;
        }
        order[count++] = i;
        if (pipeline[i].id != kFilterShuffle && pipeline[i].id != kFilterFletcher32) {
            firstCompressor = i;
        }
    }

    if (count == 0) {
        if (raw.size() != expectedBytes) {
            corrupt("unfiltered chunk holds " + sizeText(raw.size()) + ", expected " + sizeText(expectedBytes));
        }
        std::copy(raw.begin(), raw.end(), out.begin());
        return;
    }

    Scratch& scratch = threadScratch();
    const ScratchTrim trim{scratch};
    std::span<const std::byte> cur = raw;
    for (std::size_t t = 0; t < count; ++t) {
        const FilterStep& step = pipeline[order[t]];
        const bool last = t + 1 == count;
        if (step.id == kFilterFletcher32) { // checked and dropped in place: nothing decodes
            cur = checkedFletcher32(cur);
            if (last) {
                if (cur.size() != expectedBytes) {
                    corrupt("checksummed chunk holds " + sizeText(cur.size()) + ", expected " + sizeText(expectedBytes));
                }
                std::copy(cur.begin(), cur.end(), out.begin());
            }
            continue;
        }
        std::vector<std::byte>& dstVec = scratch.buffers[t % 2]; // (out when last and the size is known)
        // Only the compressor nearest the data decodes to a size known in advance.
        const bool sizeKnown = step.id == kFilterShuffle || order[t] == firstCompressor;
        const std::size_t knownSize = step.id == kFilterShuffle ? cur.size() : expectedBytes;
        if (last && knownSize != expectedBytes) {
            corrupt("unshuffled chunk holds " + sizeText(knownSize) + ", expected " + sizeText(expectedBytes));
        }
        std::span<std::byte> dst;
        if (sizeKnown) {
            if (last) {
                dst = out;
            } else {
                dst = atLeast(dstVec, knownSize);
            }
        }
        switch (step.id) {
        case kFilterShuffle:
            // HDF5 decodes with the element size stored in the filter (set at creation).
            shuffleImpl(cur, step.params.empty() ? elementSize : step.params[0], dst, false);
            break;
        case kFilterZstd:
            if (sizeKnown) {
                zstdDecodeExact(cur, dst);
            } else {
                // The size first: decoding grows dstVec, so its data() is known only after.
                const std::size_t n = zstdDecodeAny(cur, dstVec);
                dst = {dstVec.data(), n};
            }
            break;
        case kFilterDeflate:
            if (sizeKnown) {
                inflateExact(cur, dst);
            } else {
                const std::size_t n = inflateAny(cur, dstVec); // as above: grows dstVec
                dst = {dstVec.data(), n};
            }
            break;
        default:
            VX_CHECK(false); // canDecode above
        }
        if (last && !sizeKnown) { // a second compressor decoded into scratch: it must fill out exactly
            if (dst.size() != expectedBytes) {
                corrupt("chunk decodes to " + sizeText(dst.size()) + ", expected " + sizeText(expectedBytes));
            }
            std::copy(dst.begin(), dst.end(), out.begin());
        }
        cur = dst;
    }
}

void shuffleBytes(std::span<const std::byte> in, std::size_t elementSize, std::span<std::byte> out)
{
    shuffleImpl(in, elementSize, out, true);
}

void unshuffleBytes(std::span<const std::byte> in, std::size_t elementSize, std::span<std::byte> out)
{
    shuffleImpl(in, elementSize, out, false);
}

void zstdCompress(std::span<const std::byte> in, int level, std::vector<std::byte>& out)
{
    if (level < 1 || level > ZSTD_maxCLevel()) {
        throw InputError("zstd level " + std::to_string(level) + " is out of range 1.." +
                         std::to_string(ZSTD_maxCLevel()));
    }
    out.clear();
    out.resize(ZSTD_compressBound(in.size()));
    // ZSTD_compressCCtx writes the content size into the frame header, which the plugin and
    // decodeChunk use to size and check the output.
    const std::size_t n = ZSTD_compressCCtx(threadCContext(), out.data(), out.size(), in.data(), in.size(), level);
    if (ZSTD_isError(n)) {
        throw Error(std::string("zstd: compression failed: ") + ZSTD_getErrorName(n));
    }
    out.resize(n);
}

} // namespace vx::storage
