/// @file stages/render_stats.hpp
/// @brief What one frame did, each figure described once: the --stats JSON, the -v summary and
///        the gather of every rank's part to rank 0 are all written from the descriptions
///        here, not field by field. Host compilers only.
#pragma once

#include <cstdint>
#include <string>
#include <utility>
#include <vector>

#include <nlohmann/json.hpp>

#include "pipeline/mapreduce_stats.hpp"
#include "pipeline/trace.hpp"
#include "storage/volume.hpp"

namespace vx::stages {

/// What a rank counts for the bricks and fragments it handles. On rank 0 of a multi-rank
/// frame RenderStats holds the sums over ranks, and RenderStats::ranks each rank's own.
struct RankCounters {
    std::int64_t bricksRead = 0;        ///< loaded from the source (or viewed in place)
    std::int64_t bricksCast = 0;
    std::int64_t bricksEmpty = 0;       ///< found to show nothing under the TF when read, this frame or an earlier one
    std::int64_t bricksKnownEmpty = 0;  ///< of those, known from an earlier frame: not read again
    /// Behind rays that already terminated: never read. Under --ert-scope fragment (the
    /// default) a ray terminates only where one brick's own segment reaches ert, so volumes
    /// that grow opaque across bricks (a homogeneous medium) report none.
    std::int64_t bricksOccluded = 0;
    std::int64_t bricksFromCache = 0;   ///< taken from the brick cache (not assembled this frame)
    std::vector<std::int64_t> bricksPerLevel; ///< bricks loaded at each level of detail
    std::int64_t samples = 0;
    std::int64_t fragments = 0;
    std::int64_t nonFiniteVoxels = 0;   ///< NaN/Inf voxels in the level-0 bricks read (rendered transparent)
    std::uint64_t bytesAssembled = 0;   ///< float voxels copied into bricks (0 when viewed in place)
    storage::VolumeSource::IoCounters io; ///< of the source(s), this frame
    std::int64_t bricksResident = 0;    ///< CUDA: already in the GPU atlas (not read, not uploaded)
    std::int64_t bricksUploaded = 0;    ///< CUDA: copied to the GPU this frame
    std::uint64_t bytesUploaded = 0;
};

/// One rank's part of a multi-rank frame (RenderStats::ranks on rank 0).
struct RankStats {
    int rank = 0;
    RankCounters counters;
    pipeline::MapReduceStats mapReduce;
    double wallMs = 0;
    std::vector<pipeline::trace::StageSummary> stages; ///< count, total_ms, bytes (no percentiles)
};

struct RenderStats : RankCounters {
    // ---- the frame's plan: the same on every rank ----
    int brickSize = 0;                  ///< voxel cells per brick edge, as the backend chose (RenderOptions::brickAuto)
    std::int64_t bricksTotal = 0;
    std::int64_t bricksOutsideView = 0; ///< never read
    std::int64_t bricksSkippedByStats = 0; ///< empty by the store's statistics: never read
    std::pair<double, double> valueRange{0, 0}; ///< what the TF was mapped over
    // ---- this rank ----
    std::uint64_t brickCacheBytes = 0;  ///< what the brick cache holds after the frame
    std::string backend = "cpu";        ///< "cpu" or "cuda"
    std::string device;                 ///< CUDA: which device, streams, atlas, reduce
    double wallMs = 0;
    pipeline::MapReduceStats mapReduce; ///< rank 0's
    std::vector<pipeline::trace::StageSummary> stages; ///< rank 0's
    /// On rank 0 of a multi-rank run: every rank's part, index = rank; the RankCounters of
    /// this object are then their sums.
    std::vector<RankStats> ranks;
};

/// How a figure is shown.
enum class StatUnit { Count, Bytes, Ms };

/// One figure: where it goes in the JSON (group, then key; group "" is the top level) and
/// the words of the -v summary.
struct StatInfo {
    const char* group;
    const char* key;
    const char* label;
    StatUnit unit = StatUnit::Count;
};

/// Calls f(info, field...) for every RankCounters field, with that field of each of c... (a
/// std::int64_t, std::uint64_t or std::vector<std::int64_t>, const where c is): one object to
/// write or read it, two to add one to the other.
template <class F, class... Counters>
void forEachCounter(F&& f, Counters&... c)
{
    f(StatInfo{"bricks", "read", "read"}, c.bricksRead...);
    f(StatInfo{"bricks", "cast", "cast"}, c.bricksCast...);
    f(StatInfo{"bricks", "empty", "empty"}, c.bricksEmpty...);
    f(StatInfo{"bricks", "known_empty", "of them known empty (unread)"}, c.bricksKnownEmpty...);
    f(StatInfo{"bricks", "occluded", "occluded (unread)"}, c.bricksOccluded...);
    f(StatInfo{"bricks", "from_cache", "from the brick cache"}, c.bricksFromCache...);
    f(StatInfo{"bricks", "per_level", "per level of detail"}, c.bricksPerLevel...);
    f(StatInfo{"", "samples", "samples"}, c.samples...);
    f(StatInfo{"", "fragments", "fragments"}, c.fragments...);
    f(StatInfo{"", "non_finite_voxels", "NaN/Inf voxels"}, c.nonFiniteVoxels...);
    f(StatInfo{"", "bytes_assembled", "assembled", StatUnit::Bytes}, c.bytesAssembled...);
    f(StatInfo{"io", "bytes_read", "read from the file", StatUnit::Bytes}, c.io.bytesRead...);
    f(StatInfo{"io", "bytes_decoded", "decoded", StatUnit::Bytes}, c.io.bytesDecoded...);
    f(StatInfo{"io", "cache_hits", "chunk cache hits"}, c.io.cacheHits...);
    f(StatInfo{"io", "cache_misses", "chunk cache misses"}, c.io.cacheMisses...);
    f(StatInfo{"gpu", "bricks_resident", "bricks resident on the GPU"}, c.bricksResident...);
    f(StatInfo{"gpu", "bricks_uploaded", "bricks uploaded"}, c.bricksUploaded...);
    f(StatInfo{"gpu", "bytes_uploaded", "uploaded", StatUnit::Bytes}, c.bytesUploaded...);
}

/// Calls f(info, field...) for the figures of the frame's plan (the same on every rank).
template <class F, class... Stats>
void forEachPlanFigure(F&& f, Stats&... s)
{
    f(StatInfo{"bricks", "total", "total"}, s.bricksTotal...);
    f(StatInfo{"bricks", "outside_view", "outside the view"}, s.bricksOutsideView...);
    f(StatInfo{"bricks", "skipped_by_stats", "empty by the store's statistics (unread)"}, s.bricksSkippedByStats...);
}

/// Calls f(info, field...) for every MapReduceStats field (std::size_t or double).
template <class F, class... M>
void forEachMapReduceStat(F&& f, M&... m)
{
    f(StatInfo{"mapreduce", "items", "items mapped"}, m.items...);
    f(StatInfo{"mapreduce", "values_emitted", "fragments emitted"}, m.valuesEmitted...);
    f(StatInfo{"mapreduce", "values_kept", "kept"}, m.valuesKept...);
    f(StatInfo{"mapreduce", "values_sent", "sent"}, m.valuesSent...);
    f(StatInfo{"mapreduce", "values_received", "received"}, m.valuesReceived...);
    f(StatInfo{"mapreduce", "bytes_sent", "bytes sent", StatUnit::Bytes}, m.bytesSent...);
    f(StatInfo{"mapreduce", "bytes_received", "bytes received", StatUnit::Bytes}, m.bytesReceived...);
    f(StatInfo{"mapreduce", "batches_sent", "batches sent"}, m.batchesSent...);
    f(StatInfo{"mapreduce", "peak_slots", "peak slots"}, m.peakSlots...);
    f(StatInfo{"mapreduce", "map_phase_ms", "map phase", StatUnit::Ms}, m.mapPhaseMs...);
    f(StatInfo{"mapreduce", "exchange_ms", "exchange", StatUnit::Ms}, m.exchangeMs...);
    f(StatInfo{"mapreduce", "sort_ms", "sort", StatUnit::Ms}, m.sortMs...);
    f(StatInfo{"mapreduce", "reduce_ms", "reduce", StatUnit::Ms}, m.reduceMs...);
}

/// The frame's figures as JSON: the plan, the counters (bricks{...}, io{...}, gpu{...},
/// samples, ...), brick, value_range, backend, device, wall_ms, mapreduce{...}, stages[...]
/// and, on rank 0 of several, ranks[...] with each rank's counters in the same shape.
nlohmann::json statsJson(const RenderStats& stats);

/// The -v summary: a line per group of figures, then the stage table.
std::string statsSummary(const RenderStats& stats);

/// Flat bytes of a rank's part (host byte order: one job, one architecture) and back, for
/// the gather to rank 0.
std::vector<std::byte> packRankStats(const RenderStats& stats);
RankStats unpackRankStats(const std::vector<std::byte>& bytes, int rank);
/// rank 0: stats.ranks from every rank's part, and stats' counters their sums.
void mergeRankStats(RenderStats& stats, const std::vector<std::vector<std::byte>>& parts);

/// into += add, counter by counter (per-level counts element by element).
void addCounters(RankCounters& into, const RankCounters& add);
/// into += add for every MapReduceStats figure (sums over frames).
void addMapReduceStats(pipeline::MapReduceStats& into, const pipeline::MapReduceStats& add);
/// A rank's part as JSON, in statsJson's shape.
nlohmann::json rankJson(const RankStats& rank);

} // namespace vx::stages
